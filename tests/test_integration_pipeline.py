"""The whole AeroTag pipeline for real, as a user runs it (real processes, free ports, loopback only):

- `gcs demo --headless --duration 60 --scenario demo --record DIR`: the in-process world on a loopback
  Zenoh router, the station connected to it; people are tracked (each track matched to a person of the
  world's ground truth) by the real CNN stack, and the mission it recorded opens in `gcs review`;
- the same demo with `--perception sim` for 90 s tags at least one track with the watch that person
  really wears, and most tags are right;
- `gcs sim --zenoh tcp/127.0.0.1:P` + `gcs fly --connect ... --zenoh tcp/127.0.0.1:P --headless` as two
  processes: the simulated people reach the flying station's perception with no other video path;
- bad arguments get a clear message and exit 2.
"""
import re
import subprocess
import sys
from pathlib import Path

import pytest

from drivers.zenoh_session import free_tcp_endpoint

ROOT = Path(__file__).resolve().parents[1]
GCS = [sys.executable, "-m", "gcs.cli"]
SUMMARY = re.compile(r"summary: (?:camera (?P<camera>\d+) frames; )?station received (?P<received>\d+) .*?"
                     r"perception (?P<perc>\d+) frames .*?tracks (?P<tracks>\d+) \((?P<matched>\d+) matched to people\); "
                     r"tags correct (?P<correct>\d+)/(?P<tagged>\d+).*?correct \(track, watch\) pairs (?P<pairs>\d+)")


def free_udp_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def summary(out: str) -> dict:
    m = SUMMARY.search(out)
    assert m, f"no summary line in the output:\n{out[-3000:]}"
    return {k: int(v) for k, v in m.groupdict().items() if v is not None}


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    rec = tmp_path_factory.mktemp("demo_rec")
    p = subprocess.run(GCS + ["demo", "--headless", "--duration", "60", "--scenario", "demo", "--record", str(rec)],
                       cwd=ROOT, capture_output=True, text=True, timeout=240)
    return p, rec


@pytest.mark.slow
def test_demo_runs_60_s_and_tracks_the_people_it_sees(demo_run):
    p, _ = demo_run
    out = p.stdout + p.stderr
    assert p.returncode == 0, out[-3000:]
    assert "took off and landed within 60 s" in out
    s = summary(out)
    assert s["camera"] > 100 and s["received"] > 50, s  # frames came over Zenoh, not another path
    assert s["perc"] > 10, s
    assert s["matched"] >= 1, s  # a track that is a real person of the world (IoU with the truth box)


@pytest.fixture(scope="module")
def demo_sim_perception_run():
    p = subprocess.run(GCS + ["demo", "--headless", "--duration", "90", "--scenario", "demo", "--perception", "sim"],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    return p


@pytest.mark.slow
def test_demo_tags_a_track_with_the_watch_its_person_wears(demo_sim_perception_run):
    # The tag itself is asserted with the simulated perception (detections from the world's truth with
    # realistic noise, misses and id switches), the documented crowd/CI mode: with the real CNN stack the
    # frame rate the 2 shared cores allow decides whether a tag is reached in the run, which is a figure
    # for `gcs bench demo`, not a pass/fail test.
    p = demo_sim_perception_run
    out = p.stdout + p.stderr
    assert p.returncode == 0, out[-3000:]
    s = summary(out)
    assert s["correct"] >= 1 and s["pairs"] >= 1, f"no track tagged with its person's watch in 90 s: {s}"
    assert s["correct"] >= 0.8 * s["tagged"], f"most tags must name the watch the person wears: {s}"


@pytest.mark.slow
def test_demo_recording_opens_in_review(demo_run):
    from gcs.recording.replay import Mission

    p, rec = demo_run
    assert p.returncode == 0
    missions = [d.parent for d in rec.rglob("mission.db")]
    assert len(missions) == 1, list(rec.rglob("*"))
    with Mission.open(missions[0], read_only=True) as m:
        info = m.info()
        assert info.frames > 10
        t = m.frame_times()
        assert any(m.tracks_of_frame(seq) for seq, _ in m.frames_between(float(t[0]), float(t[-1]))), \
            "the mission has frames but no tracks"
    r = subprocess.run(GCS + ["--set", "web.supervisor_port=-1", "review", str(missions[0]), "--port", "0",
                              "--duration", "3", "--read-only"], cwd=ROOT, capture_output=True, text=True, timeout=90)
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"review of {info.mission_id}" in r.stdout


def watch_the_field_plan(path: Path) -> Path:
    """A QGroundControl plan: take off to 5 m, fly to where the demo scenario puts the
    drone (south of the field, its camera on the field's centre (a region of interest), watch for 30 s, land."""
    import json

    from drivers.sim.scenario import load_scenario

    sc = load_scenario("demo")
    geo, d = sc.drone_geo(0.0)
    o = sc.origin

    def item(n, cmd, params, lat=0.0, lon=0.0, alt=0.0, frame=3):
        return {"AMSLAltAboveTerrain": None, "Altitude": alt, "AltitudeMode": 1, "autoContinue": True,
                "command": cmd, "doJumpId": n, "frame": frame, "params": params + [lat, lon, alt], "type": "SimpleItem"}

    items = [item(1, 22, [0, 0, 0, None], geo.latitude_deg, geo.longitude_deg, d.up_m),  # takeoff
             item(2, 16, [0, 0, 0, d.yaw_deg], geo.latitude_deg, geo.longitude_deg, d.up_m),  # waypoint
             item(3, 195, [0, 0, 0, 0], o.latitude_deg, o.longitude_deg, 0.0),  # camera on the field's centre
             item(4, 19, [30, 0, 0, d.yaw_deg], geo.latitude_deg, geo.longitude_deg, d.up_m),  # loiter 30 s
             item(5, 21, [0, 0, 0, None], geo.latitude_deg, geo.longitude_deg, 0.0)]  # land
    path.write_text(json.dumps({"fileType": "Plan", "version": 1, "groundStation": "AeroTag",
                                "mission": {"cruiseSpeed": 8.0, "hoverSpeed": 5.0, "firmwareType": 12, "vehicleType": 2,
                                            "items": items, "plannedHomePosition": [None, None, None], "version": 2},
                                "geoFence": {"circles": [], "polygons": [], "version": 2},
                                "rallyPoints": {"points": [], "version": 2}}))
    return path


@pytest.mark.slow
def test_gcs_sim_and_gcs_fly_processes_track_the_simulated_people_over_zenoh_only(tmp_path):
    plan = watch_the_field_plan(tmp_path / "watch.plan")
    endpoint, port = free_tcp_endpoint(), free_udp_port()
    sim = subprocess.Popen(GCS + ["sim", "--zenoh", endpoint, "--mavlink", f"udpout://127.0.0.1:{port}",
                                  "--size", "640x360", "--duration", "120", "--quiet"], cwd=ROOT,
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        lines = []
        while not any("world 'demo' on Zenoh" in ln for ln in lines):
            lines.append(sim.stdout.readline())
            assert lines[-1] and len(lines) < 20, lines  # EOF: the simulator died
        fly = subprocess.run(GCS + ["fly", "--connect", f"udpin://127.0.0.1:{port}", "--zenoh", endpoint,
                                    "--headless", "--plan", str(plan), "--timeout", "120", "--sim-truth"],
                             cwd=ROOT, capture_output=True, text=True, timeout=150)
    finally:
        sim.terminate()
        sim.wait(timeout=20)
    out = fly.stdout + fly.stderr
    assert fly.returncode == 0, out[-3000:]
    s = summary(out)
    assert "camera" not in s  # the station has no camera of its own: every frame came over Zenoh
    assert s["received"] > 20 and s["perc"] > 5, s
    assert s["matched"] >= 1, s  # the station's tracks are the simulated people (truth boxes)


@pytest.mark.parametrize("argv, message", [
    (["demo", "--size", "big"], "--size expects WxH"),
    (["demo", "--fps", "0"], "--fps must be between 1 and 60"),
    (["demo", "--duration", "0"], "--duration must be positive"),
    (["demo", "--scenario", "no-such-scenario"], "no-such-scenario"),
    (["sim", "--size", "10x10"], "--size expects WxH"),
    (["fly", "--connect", "udpin://127.0.0.1:0", "--duration", "-1"], "--duration must be positive"),
])
def test_bad_arguments_get_a_clear_message(argv, message):
    p = subprocess.run(GCS + argv, cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, p.stdout + p.stderr
    assert message in p.stdout + p.stderr


def _stage_names(station) -> list[str]:
    return [name for name, _, _ in station._stages]


def test_bootstrap_wires_the_pipeline_only_where_there_is_video(monkeypatch):
    from gcs.bootstrap import bootstrap
    from gcs.config import load_config

    class Link:  # bootstrap only stores it; no stage runs here
        pass

    none = bootstrap(load_config(None, []), vehicle=Link())
    assert not {"perception", "posture", "fusion", "video_source"} & set(_stage_names(none))
    zen = bootstrap(load_config(None, ['zenoh.connect=["tcp/127.0.0.1:9"]']), vehicle=Link())
    names = _stage_names(zen)
    assert names.index("zenoh_video") < names.index("perception") < names.index("posture") < names.index("fusion")
    assert zen.ctx.perception_mode == "real"
    src = bootstrap(load_config(None, ["video.source=/some/file.mp4"]), vehicle=Link(), truth=True)
    assert {"video_source", "perception", "posture", "fusion", "truth"} <= set(_stage_names(src))
    assert "zenoh_video" not in _stage_names(src)
    with pytest.raises(ValueError, match="perception 'cnn' is not one of real, sim, none"):
        bootstrap(load_config(None, []), vehicle=Link(), perception="cnn")


@pytest.mark.slow
def test_a_video_file_reaches_perception_and_a_missing_one_says_why():
    import asyncio

    from gcs.bootstrap import bootstrap
    from gcs.config import load_config
    from drivers.datasets import vtest_avi

    class Link:
        pass

    most = [0]

    async def count_tracks(station):
        sub = station.bus.subscribe("tracks")
        while not station.stopping:
            frame, tracks = await sub.get()
            most[0] = max(most[0], len(tracks))

    def run(source: str, seconds: float):
        st = bootstrap(load_config(None, [f"video.source={source}"]), vehicle=Link(), zenoh=False,
                       extra_stages=[("count", count_tracks)])
        st._stages = [s for s in st._stages if s[0] in ("video_source", "perception", "alerts", "count")]
        asyncio.run(st.run(seconds))
        return st

    st = run(str(vtest_avi()), 15.0)
    assert st.state.stats["video"]["decoded"] > 10
    assert st.state.stats["perception"]["frames"] > 3
    assert most[0] >= 2, "no tracks of vtest.avi's pedestrians"  # a crowd walks through that video
    bad = run("/no/such/video.mp4", 2.0)
    assert bad.state.frame is None
    assert any(a.kind == "video_lost" and "video file not found" in a.message for a in bad.state.alerts)
