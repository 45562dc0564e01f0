"""A short soak as a test (the long one is `gcs bench soak --minutes 10`): 100 watches at 50 Hz and 50
tracked people through a real station for 15 s — every batch reaches the station's bus, the floor
receives the station's people, the watches all stay online."""
from __future__ import annotations

import pytest


@pytest.mark.slow
def test_short_soak_loses_nothing():
    from gcs.lab.benchmarks.soak import soak

    r = soak(minutes=0.25, watches=100, rate_hz=50.0, batch_hz=10.0, people=50, fps=10.0, warmup_s=3.0,
             progress=lambda _s: None)
    assert r["online"] == 100
    assert r["sent"] >= 100 * 10 * 14  # the watches really sent ~15 s of batches
    assert r["lost"] == 0 and r["bus_dropped"] == 0, r
    assert r["floor_people_max"] == 50 and r["floor_people_msgs"] > 10, r
    assert r["errors"] == {}, r


@pytest.mark.slow
def test_a_stalled_station_loses_no_watch_data():
    """The station's event loop frozen for 6 s (a machine overloaded by other jobs) while 300 watches
    stream: the batches that pile up meanwhile — more than the 10 000 the bus's queue used to hold —
    all reach the consumer, merged per watch; nothing dropped, so no data_dropped alert."""
    from gcs.lab.benchmarks.soak import soak

    r = soak(minutes=0.25, watches=300, rate_hz=50.0, batch_hz=10.0, people=10, fps=10.0, warmup_s=3.0,
             progress=lambda _s: None, stall_s=6.0, stall_every_s=8.0)
    assert r["online"] == 300
    assert r["handoff_max"] > 10_000, r  # the stall really piled up more than the old bound
    assert r["lost"] == 0 and r["lost_samples"] == 0 and r["bus_dropped"] == 0, r
    assert r["bus"]["coalesced"] > 0 and r["bus"]["dropped_units"] == 0, r
    assert r["data_dropped_alerts"] == 0, r
