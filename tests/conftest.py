"""What the tests share: the one way to wait for something to happen (no sleeps sized by guess)."""
from __future__ import annotations

import time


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
