"""What the tests share: the one way to wait for something to happen (no sleeps sized by guess), and
the simulated vehicle with a MAVSDK link to it (tests/_vehicle_harness.py)."""
from __future__ import annotations

import time

import pytest


def wait_until(pred, what: str = "the condition", timeout_s: float = 15.0, period_s: float = 0.05, *,
               show=None, tick=None):
    """Poll `pred` until it returns something truthy, and return that. After `timeout_s`, an
    AssertionError naming `what` (and what `show()` says, the state last seen). `tick()` runs between
    polls, for a test that drives something while it waits."""
    deadline = time.monotonic() + timeout_s
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}"
                                 + (f"; last seen: {show()}" if show else ""))
        if tick is not None:
            tick()
        time.sleep(period_s)


@pytest.fixture(scope="module")
def vehicle_pair(tmp_path_factory):
    """A simulated PX4 vehicle and a MAVSDK link to it over UDP, recording a tlog; one per test module
    (connecting costs seconds)."""
    from _vehicle_harness import Pair

    p = Pair(tlog_path=tmp_path_factory.mktemp("tlog") / "link.tlog")
    yield p
    p.close()


@pytest.fixture
def vehicle(vehicle_pair):
    """The module's vehicle pair, the vehicle back on the ground at home with no faults."""
    vehicle_pair.reset()
    return vehicle_pair
