"""The fixed-lag output (fusion/fixed_lag.py) on a real SortTracker fed scripted detections."""
import numpy as np
import pytest

from fusion.fixed_lag import FixedLagOutput, FixedLagParams, lag_frames
from fusion.sort import SortTracker
from fusion.types import Detection

RED = np.array([1.0, 0.0, 0.0], np.float32)
BLUE = np.array([0.0, 1.0, 0.0], np.float32)


def walker(frame, x0=100.0, v=4.0, colour=RED):
    x = x0 + v * frame
    return Detection((x, 200.0, x + 40.0, 300.0), 0.9, embedding=colour)


def run(frames_dets, tracker, lag):
    """(live output, fixed-lag output) as {frame: {track id: box}}, and the lag per release."""
    live, lagged, delays = {}, {}, []
    for f, dets in frames_dets:
        snaps = tracker.update(dets)
        live[f] = {s.track_id: s.box_xyxy for s in snaps}
        for g, ss in lag.observe(f, tracker, snaps):
            lagged[g] = {s.track_id: s.box_xyxy for s in ss}
            delays.append(f - g)
    for g, ss in lag.flush():
        lagged[g] = {s.track_id: s.box_xyxy for s in ss}
    return live, lagged, delays


def test_frames_before_confirmation_are_reported_and_nothing_is_held_longer_than_the_lag():
    seq = [(f, [walker(f)]) for f in range(1, 21)]
    live, lagged, delays = run(seq, SortTracker(n_init=3), FixedLagOutput(lag=3))
    assert [f for f in live if live[f]] == list(range(3, 21))  # live: only once confirmed
    assert [f for f in lagged if lagged[f]] == list(range(1, 21))  # every frame the person was seen
    assert set(delays) == {3}
    assert {i for f in lagged for i in lagged[f]} == {"1"}
    # the box is the detection's (median size of a constant-size walker = itself)
    assert lagged[1]["1"] == pytest.approx(walker(1).box_xyxy)


def test_a_gap_that_closes_within_the_lag_is_bridged_on_the_line_between_its_ends():
    seen = [f for f in range(1, 31) if not 11 <= f <= 13]
    seq = [(f, [walker(f)] if f in seen else []) for f in range(1, 31)]
    live, lagged, _ = run(seq, SortTracker(n_init=3, iou_threshold=0.1), FixedLagOutput(lag=3))
    assert not live[12] and not live[13]  # live reports at most one frame's prediction
    for f in (11, 12, 13):
        assert lagged[f]["1"] == pytest.approx(walker(f).box_xyxy, abs=1e-6)


def test_a_short_false_track_is_never_reported():
    seq = [(f, [walker(f)] + ([walker(f, x0=500.0, v=0.0)] if f in (5, 6) else [])) for f in range(1, 16)]
    _, lagged, _ = run(seq, SortTracker(n_init=3), FixedLagOutput(lag=3))
    assert {i for f in lagged for i in lagged[f]} == {"1"}


def test_lag_zero_is_the_causal_output_plus_nothing_of_the_future():
    seq = [(f, [walker(f)]) for f in range(1, 10)]
    live, lagged, delays = run(seq, SortTracker(n_init=3), FixedLagOutput(lag=0, size_window=1))
    assert set(delays) == {0}
    assert {f: set(v) for f, v in lagged.items()} == {f: set(v) for f, v in live.items()}


def test_a_person_lost_past_the_trackers_memory_is_chained_back_to_their_id():
    # the tracker forgets a confirmed track after 5 missed frames; the person reappears after 12
    def seq():
        for f in range(1, 61):
            dets = [walker(f, x0=600.0, v=-3.0, colour=BLUE)]  # a second person keeps walking
            if not 20 <= f <= 31:
                dets.append(walker(f))
            yield f, dets

    _, plain, _ = run(seq(), SortTracker(n_init=3, max_age=5, iou_threshold=0.1), FixedLagOutput(lag=3))
    lag = FixedLagOutput(lag=3, chain_max_gap=20)
    _, chained, _ = run(seq(), SortTracker(n_init=3, max_age=5, iou_threshold=0.1), lag)

    def red_ids(out):
        return {i for f in out for i, b in out[f].items() if b[0] < 400 and f > 5}
    assert len(red_ids(plain)) == 2  # without chaining: two ids for one person
    assert len(red_ids(chained)) == 1 and lag.chained == 1
    assert {i for f in chained for i in chained[f]} == {"1", "2"}  # the other person kept theirs


def test_two_people_are_not_chained_into_one_id():
    def seq():
        for f in range(1, 50):
            dets = [walker(f)] if f < 20 else []
            if f >= 30:  # someone else, other colour, appears where the first left
                dets.append(walker(f - 10, colour=BLUE))
            yield f, dets

    lag = FixedLagOutput(lag=3, chain_max_gap=20)
    _, out, _ = run(seq(), SortTracker(n_init=3, max_age=5), lag)
    assert lag.chained == 0
    assert len({i for f in out for i in out[f]}) == 2


@pytest.mark.parametrize("bad", [{"lag": -1}, {"max_gap": -2}, {"size_window": 0}, {"chain_max_gap": -1}])
def test_bad_settings_are_refused_with_their_name(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        FixedLagOutput(**bad)


def test_frames_out_of_order_are_refused():
    tr, lag = SortTracker(), FixedLagOutput()
    lag.observe(5, tr, tr.update([walker(5)]))
    with pytest.raises(ValueError, match="frame 5 after frame 5"):
        lag.observe(5, tr, tr.update([walker(5)]))


def test_lag_frames_from_seconds():
    assert lag_frames(0.5, 7.0) == 3
    assert lag_frames(0.5, 30.0) == 15
    assert lag_frames(0.0, 7.0) == 0
    with pytest.raises(ValueError):
        lag_frames(-0.1, 7.0)
    with pytest.raises(ValueError):
        lag_frames(0.5, 0.0)


def test_gcs_track_lag_writes_the_frames_before_confirmation(tmp_path):
    import subprocess
    import sys

    from drivers.datasets import PETS_DET, vtest_avi

    def gcs(*args):
        return subprocess.run([sys.executable, "-m", "gcs.cli", *args], capture_output=True, text=True,
                              timeout=300)

    common = [str(vtest_avi()), "--max-frames", "12", "--pose", "none", "--detections", str(PETS_DET),
              "--score", "10"]
    live, lagged = tmp_path / "live.txt", tmp_path / "lag.txt"
    assert gcs("track", *common, "-o", str(live)).returncode == 0
    r = gcs("track", *common, "-o", str(lagged), "--lag", "3")
    assert r.returncode == 0, r.stderr
    frames = lambda p: [int(line.split(",")[0]) for line in p.read_text().splitlines()]  # noqa: E731
    assert min(frames(live)) == 3 and min(frames(lagged)) == 1  # n_init = 3
    assert max(frames(lagged)) == 12  # the end of the file flushes the held-back frames
    assert len(frames(lagged)) > len(frames(live))
    r = gcs("track", "x.avi", "-o", str(tmp_path / "o.txt"), "--lag", "-1")
    assert r.returncode == 2 and "--lag must be >= 0" in r.stderr
    r = gcs("track", "x.avi", "-o", str(tmp_path / "o.txt"), "--lag", "3", "--offline")
    assert r.returncode == 2 and "exclude each other" in r.stderr


@pytest.mark.slow
def test_station_stage_publishes_each_frame_late_with_its_own_frame():
    """perception.fixed_lag_frames = 3: "tracks" carries frame k when frame k + 3 is processed, with
    the people seen in the frames before their tracks were confirmed (n_init 4 under the lag)."""
    import asyncio

    from drivers.video import open_source
    from drivers.datasets import vtest_avi
    from gcs.config import load_config
    from gcs.stages.perception import perception_stage
    from gcs.station import Station

    src = open_source(vtest_avi())
    clip = [f for _, f in zip(range(7), src.frames())]
    src.close()

    async def go():
        cfg = load_config(None, ["tracker.name=sort", "perception.fixed_lag_frames=3",
                                 "perception.pose=none"])
        station = Station(cfg)
        out = station.bus.subscribe("tracks")
        station.add_stage("perception", perception_stage, restart=False)
        runner = asyncio.create_task(station.run())
        while station.ctx.perception is None:
            await asyncio.sleep(0.05)
        for i, f in enumerate(clip, start=1):
            station.bus.publish("frame", f)
            while station.state.stats.get("perception", {}).get("frames", 0) < i:
                await asyncio.sleep(0.02)
        results = []
        while True:
            try:
                results.append(out.get_nowait())
            except Exception:
                break
        station.stop()
        await runner
        return results

    results = asyncio.run(go())
    assert [frame.seq for frame, _ in results] == [1, 2, 3, 4]  # 5 to 7 are still held back
    assert len(results[0][1]) >= 2  # frame 1: before any track was confirmed, reported
    assert all(s.time_since_update == 0 for _, snaps in results for s in snaps)


def test_a_bad_fixed_lag_setting_is_refused():
    from gcs.stages.perception import fixed_lag_output

    for bad in (-1, 0.5, "3", True):
        with pytest.raises(ValueError, match="fixed_lag_frames"):
            fixed_lag_output({"perception": {"fixed_lag_frames": bad}})
    assert fixed_lag_output({"perception": {}}) is None
    assert fixed_lag_output({"perception": {"fixed_lag_frames": 3}}, "v").params.lag == 3
