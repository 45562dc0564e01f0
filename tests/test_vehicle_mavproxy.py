"""Another ground station against our simulated vehicle: MAVProxy (PyPI `mavproxy`, its own
pymavlink link) reads the telemetry, changes modes, arms, takes off and flies a mission, with what a
user types at its prompt. So the simulated vehicle speaks MAVLink to clients other than our driver.

MAVProxy 1.8.75's `mode NAME` is broken against PX4 with pymavlink 2.4 (it passes pymavlink's
(base, main, sub) tuple as one float: "required argument is not a float"), so the modes go as a
MAVProxy user would then send them: `long DO_SET_MODE 1 MAIN SUB` (its cmdlong module). The vehicle
is `gcs sim` itself, a separate process, as a user would start it.
"""
from __future__ import annotations

import os
import queue
import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from drivers.sim.vehicle import DEFAULT_HOME, enu_to_geo
from drivers.sim.vehicle.params import DEFAULT_PARAMS

REPO = Path(__file__).resolve().parent.parent
PEERS = REPO / ".peers" / "mavproxy"  # `make test` installs MAVProxy there (Makefile: peers)
MAVPROXY = PEERS / "bin" / "mavproxy.py"


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Prompt:
    """MAVProxy on a pipe: type a line, wait for what it prints."""

    def __init__(self, args: list[str], cwd: Path) -> None:
        assert MAVPROXY.exists(), f"MAVProxy is not installed in {PEERS}: run `make peers` (part of `make test`)"
        env = dict(os.environ, HOME=str(cwd), PYTHONUNBUFFERED="1",
                   PYTHONPATH=os.pathsep.join(filter(None, [str(PEERS), os.environ.get("PYTHONPATH")])))
        self.p = subprocess.Popen([sys.executable, str(MAVPROXY), *args], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                  stderr=subprocess.STDOUT, text=True, env=env, cwd=cwd)
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=lambda: [self.lines.put(ln) for ln in self.p.stdout], daemon=True).start()

    def type(self, line: str) -> None:
        self.p.stdin.write(line + "\n")
        self.p.stdin.flush()

    def expect(self, text: str, timeout_s: float = 20.0) -> str:
        """The next line (after the last one matched) that holds `text`."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                ln = self.lines.get(timeout=0.2)
            except queue.Empty:
                continue
            if text in ln:
                return ln
            self.seen.append(ln)
        raise AssertionError(f"MAVProxy did not print {text!r} within {timeout_s} s; it printed: "
                             f"{''.join(self.seen[-30:])}")

    def expect_all(self, texts: list[str], timeout_s: float = 30.0) -> None:
        """Each of `texts` on some line, in any order."""
        deadline = time.monotonic() + timeout_s
        left = list(texts)
        while left:
            try:
                ln = self.lines.get(timeout=max(0.01, deadline - time.monotonic()))
            except queue.Empty:
                raise AssertionError(f"MAVProxy did not print {left} within {timeout_s} s; it printed: "
                                     f"{''.join(self.seen[-30:])}") from None
            self.seen.append(ln)
            left = [t for t in left if t not in ln]

    def relative_alt_m(self) -> float:
        self.type("status GLOBAL_POSITION_INT")
        line = self.expect("relative_alt", 10)
        return float(re.search(r"relative_alt\W+(-?\d+)", line).group(1)) / 1000.0

    def wait_alt(self, pred, what: str, timeout_s: float = 30.0) -> float:
        deadline = time.monotonic() + timeout_s
        while True:
            alt = self.relative_alt_m()
            if pred(alt):
                return alt
            if time.monotonic() > deadline:
                raise AssertionError(f"MAVProxy never saw {what} (last relative_alt {alt} m)")
            time.sleep(0.5)

    def close(self) -> None:
        if self.p.poll() is None:
            self.p.terminate()
            try:
                self.p.wait(10)
            except subprocess.TimeoutExpired:
                self.p.kill()


def test_mavproxy_reads_telemetry_changes_modes_arms_takes_off_and_flies_a_mission(tmp_path):
    port = free_udp_port()
    sim = subprocess.Popen([sys.executable, "-m", "gcs.cli", "sim", "--mavlink", f"udpout://127.0.0.1:{port}",
                            "--param", "MPC_XY_CRUISE=10", "--param", "MPC_Z_VEL_MAX_UP=5", "--param",
                            "MPC_LAND_SPEED=4", "--param", "MPC_Z_VEL_MAX_DN=4"],
                           cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO)), stdout=subprocess.DEVNULL,
                           stderr=subprocess.PIPE, text=True)
    home = DEFAULT_HOME
    wp = enu_to_geo(home, 0.0, 20.0, 6.0)
    plan = tmp_path / "square.txt"  # QGC WPL 110, what MAVProxy's `wp load` reads
    plan.write_text("QGC WPL 110\n"
                    f"0\t1\t0\t16\t0\t0\t0\t0\t{home.latitude_deg}\t{home.longitude_deg}\t"
                    f"{home.absolute_altitude_m}\t1\n"
                    "1\t0\t3\t22\t0\t0\t0\t0\t0\t0\t6\t1\n"
                    f"2\t0\t3\t16\t0\t0\t0\t0\t{wp.latitude_deg:.7f}\t{wp.longitude_deg:.7f}\t6\t1\n"
                    "3\t0\t3\t20\t0\t0\t0\t0\t0\t0\t0\t1\n")
    mp = Prompt([f"--master=udpin:127.0.0.1:{port}", "--nowait", f"--state-basedir={tmp_path}",
                 "--default-modules=mode,wp,arm,cmdlong,param,misc"], tmp_path)
    try:
        # telemetry (heartbeat, GPS_RAW_INT, GLOBAL_POSITION_INT) and the parameter list (PARAM_REQUEST_LIST)
        mp.expect_all(["online system 1", "GPS lock at 488 meters", "Mode LOITER",
                       f"Received {len(DEFAULT_PARAMS)} parameters"], 40)
        mp.type("mode")
        mp.expect("Available modes:")
        mp.type("long DO_SET_MODE 1 3 0")  # POSCTL
        mp.expect("Mode POSCTL")
        mp.type("long DO_SET_MODE 1 4 3")  # back to Hold (PX4's AUTO.LOITER)
        mp.expect("Mode LOITER")
        mp.type("arm throttle")
        mp.expect("ARMED")
        mp.type(f"takeoff {home.absolute_altitude_m + 6:.0f}")  # PX4 takes NAV_TAKEOFF's altitude as AMSL
        mp.expect("NAV_TAKEOFF: ACCEPTED")
        assert mp.wait_alt(lambda a: a > 5.5, "the vehicle at 6 m") < 7.0
        mp.type(f"wp load {plan}")
        mp.expect("MISSION_ACK: TYPE_MISSION: ACCEPTED")
        mp.type("long DO_SET_MODE 1 4 4")  # MISSION
        mp.expect("Mode MISSION")
        mp.expect("waypoint 2", 40)  # MISSION_CURRENT, as MAVProxy reports it
        mp.expect("waypoint 3", 40)  # the 20 m leg flown: on to the mission's RTL
        mp.expect("Mission finished", 60)  # STATUSTEXT: home and landed
        mp.expect("DISARMED", 30)  # auto-disarmed
        assert mp.relative_alt_m() < 0.3
    finally:
        mp.close()
        sim.terminate()
        try:
            sim.wait(10)
        except subprocess.TimeoutExpired:
            sim.kill()
