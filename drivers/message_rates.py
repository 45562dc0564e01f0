"""The telemetry rates the camera geometry needs, asked of the autopilot (MAV_CMD_SET_MESSAGE_INTERVAL).

PX4's and ArduPilot's default streams on a telemetry radio are slower than a moving camera's pose
needs (ArduPilot's SRx_EXTRA1 sends ATTITUDE at 4 Hz; PX4's "normal" profile ATTITUDE_QUATERNION at
~20 Hz): at 10 Hz a 30 deg/s pan moves the pose 1.5 deg between samples. So on connecting the driver
asks for each stream in `WANTED_HZ`, one command at a time, retrying an unanswered one, and records
each answer in `RateRequests.answers` (accepted, denied, unsupported, no answer). A refusal is
logged once and is no fault: the geometry then runs at whatever rate comes, and says so in its
error budget (docs/vehicle.md).
"""
from __future__ import annotations

import asyncio
import logging
import os
import threading

log = logging.getLogger("drivers.message_rates")

CMD_SET_MESSAGE_INTERVAL = 511
# message id -> (name, Hz)
WANTED_HZ = {31: ("ATTITUDE_QUATERNION", 50.0), 33: ("GLOBAL_POSITION_INT", 10.0),
             285: ("GIMBAL_DEVICE_ATTITUDE_STATUS", 10.0)}
# a component id of its own (MAV_COMP_ID_USER1), so the answers to MAVSDK's own SET_MESSAGE_INTERVALs
# (it asks for streams too, as component 190) are not taken for ours
SOURCE_COMPONENT = 25
_RESULTS = {0: "accepted", 1: "temporarily rejected", 2: "denied", 3: "unsupported", 4: "failed"}


class RateRequests:
    """Sends the requests through `send(bytes)` as (system, component) `source`; `on_message` takes
    the link's parsed messages (the reader thread) to see the COMMAND_ACKs."""

    def __init__(self, send, *, source: tuple[int, int] = (245, SOURCE_COMPONENT), wanted=None) -> None:
        os.environ.setdefault("MAVLINK20", "1")
        from pymavlink.dialects.v20 import common as mavlink

        self._send = send
        self._mav = mavlink.MAVLink(None, srcSystem=source[0], srcComponent=source[1])
        self.source = source
        self.wanted = dict(WANTED_HZ if wanted is None else wanted)
        self.answers: dict[str, str] = {}
        self._ack: int | None = None
        self._acked = threading.Event()

    def on_message(self, msg) -> None:
        if (msg.get_type() == "COMMAND_ACK" and msg.command == CMD_SET_MESSAGE_INTERVAL
                and (msg.target_system, msg.target_component) in (self.source, (0, 0))):  # (0, 0): MAVLink 1
            self._ack = msg.result
            self._acked.set()

    def _ask(self, target: tuple[int, int], msg_id: int, hz: float) -> None:
        self._acked.clear()
        self._send(self._mav.command_long_encode(
            target[0], target[1], CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 1e6 / hz, 0, 0, 0, 0, 0).pack(self._mav))

    def _answered(self, name: str, hz: float, answer: str) -> None:
        self.answers[name] = answer
        if answer != "accepted":
            log.warning("the autopilot did not set %s to %g Hz (%s): the camera pose uses the rate it sends",
                        name, hz, answer)

    async def request(self, target: tuple[int, int], *, tries: int = 3, timeout_s: float = 1.0) -> dict[str, str]:
        loop = asyncio.get_running_loop()
        for msg_id, (name, hz) in self.wanted.items():
            answer = "no answer"
            for _ in range(tries):
                self._ask(target, msg_id, hz)
                if await loop.run_in_executor(None, self._acked.wait, timeout_s):
                    answer = _RESULTS.get(self._ack, f"result {self._ack}")
                    if self._ack != 1:  # temporarily rejected: ask again
                        break
            self._answered(name, hz, answer)
        return self.answers

    def request_blocking(self, target: tuple[int, int], *, tries: int = 3, timeout_s: float = 1.0,
                         stop: threading.Event | None = None) -> dict[str, str]:
        """`request` for a thread of its own (the relay's listener); `stop` ends it early."""
        for msg_id, (name, hz) in self.wanted.items():
            answer = "no answer"
            for _ in range(tries):
                if stop is not None and stop.is_set():
                    return self.answers
                self._ask(target, msg_id, hz)
                if self._acked.wait(timeout_s):
                    answer = _RESULTS.get(self._ack, f"result {self._ack}")
                    if self._ack != 1:
                        break
            self._answered(name, hz, answer)
        return self.answers
