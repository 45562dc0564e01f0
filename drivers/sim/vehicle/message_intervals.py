"""MAV_CMD_SET_MESSAGE_INTERVAL as PX4 honours it: a stream's period per message id, the vehicle's
default until a station asks for another (param2 microseconds; -1 stops it, 0 restores the default)."""
from __future__ import annotations

import math

MIN_PERIOD_S = 0.002  # faster than 500 Hz is refused (PX4 caps streams by the link's bandwidth anyway)


class MessageIntervals:
    def __init__(self, defaults_s: dict[int, float]) -> None:
        self.defaults_s = dict(defaults_s)
        self.requested_s: dict[int, float | None] = {}  # None: stopped

    def period_s(self, msg_id: int) -> float | None:
        """The stream's period now; None when stopped."""
        if msg_id in self.requested_s:
            return self.requested_s[msg_id]
        return self.defaults_s.get(msg_id)

    def set(self, msg_id: float, interval_us: float) -> bool:
        """The command's params 1 and 2; False (the command is denied) for values that are no message
        id or no interval. A message this simulation does not stream is accepted and left alone (the
        simulated PX4 always did: MAVSDK asks for streams of its own)."""
        if not (math.isfinite(msg_id) and math.isfinite(interval_us)) or not 0 <= msg_id < 2 ** 24:
            return False
        mid = int(msg_id)
        if mid not in self.defaults_s:
            return interval_us >= -1
        if interval_us == 0:
            self.requested_s.pop(mid, None)
        elif interval_us == -1:
            self.requested_s[mid] = None
        elif interval_us > 0 and interval_us / 1e6 >= MIN_PERIOD_S:
            self.requested_s[mid] = interval_us / 1e6
        else:
            return False
        return True
