"""Shared harness for the vehicle tests: an event loop on a thread, a simulated vehicle and a MAVSDK
link to it, shared across a module (connecting costs a second or two)."""
from __future__ import annotations

import asyncio
import threading
from contextlib import contextmanager

from drivers.mavsdk_vehicle import MavsdkVehicle
from drivers.sim.vehicle import SimVehicle, geo_to_enu

from conftest import wait_until  # noqa: F401  (the harness's users import it from here)


class LoopThread:
    def __init__(self) -> None:
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, name="test-loop", daemon=True)
        self.thread.start()

    def run(self, coro, timeout_s: float = 20.0):
        """Run `coro` on the loop; a hang fails the test after `timeout_s` instead of hanging pytest."""
        return asyncio.run_coroutine_threadsafe(coro, self.loop).result(timeout_s)

    def call(self, fn, *args) -> None:
        self.loop.call_soon_threadsafe(fn, *args)

    def close(self) -> None:
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(timeout=5)


# A brisk vehicle, so that flights in tests take seconds (the physics are the same, only faster).
FAST = {"MPC_Z_VEL_MAX_UP": 5.0, "MPC_Z_VEL_MAX_DN": 4.0, "MPC_LAND_SPEED": 4.0, "MPC_XY_CRUISE": 10.0,
        "COM_DISARM_LAND": 0.5, "MPC_YAWRAUTO_MAX": 180.0}


class Pair:
    """A SimVehicle and a connected MavsdkVehicle, recording a tlog."""

    def __init__(self, tlog_path=None, sim_params=FAST, **link_options) -> None:
        self.lt = LoopThread()
        self.sim = SimVehicle("udpin://127.0.0.1:0", params=sim_params).start()
        self.link = MavsdkVehicle(f"udpout://127.0.0.1:{self.sim.port}", tlog=tlog_path, **link_options)
        self.lt.run(self.link.connect(10.0))
        wait_until(lambda: self.link.state.gps_fix == "FIX_3D" and self.link.state.home is not None,
                   "GPS fix and home")

    def run(self, coro, timeout_s: float = 20.0):
        return self.lt.run(coro, timeout_s)

    @property
    def state(self):
        return self.link.state

    def reset(self) -> None:
        """The vehicle back on the ground at home, no faults, and the station having seen it."""
        self.sim.reset()
        wait_until(lambda: self.link.connected and not self.state.armed and self.state.landed_state == "on_ground"
                   and self.state.relative_altitude_m < 0.3 and self.state.flight_mode == "HOLD"
                   and self.state.gps_fix == "FIX_3D", "the reset vehicle on the ground")

    def close(self) -> None:
        try:
            self.run(self.link.close(), 10)
        finally:
            self.sim.stop()
            self.lt.close()


def local(v: Pair) -> tuple[float, float]:
    """Where the station sees the vehicle, (east, north) metres from the simulator's home."""
    pos = v.state.position
    return geo_to_enu(v.sim.home, pos.latitude_deg, pos.longitude_deg)


def take_off(v: Pair, alt: float, *, within_m: float = 0.4) -> None:
    """Arm, take off to `alt` and wait until the station sees it hovering there."""
    v.run(v.link.arm())
    v.run(v.link.takeoff(alt))
    wait_until(lambda: v.state.relative_altitude_m > alt - within_m and v.state.flight_mode == "HOLD",
               f"hovering at {alt} m", show=lambda: v.state)


@contextmanager
def web_station_on_sim_vehicle():
    """The station built as `gcs fly` builds it, with both web views on free ports, over MAVSDK/UDP to
    a simulated vehicle (FAST), on its own thread: yields the running ui_synthetic.StationThread once
    the station is connected and knows home."""
    import ui_synthetic as syn
    from gcs.bootstrap import bootstrap
    from gcs.config import load_config

    sim = SimVehicle("udpin://127.0.0.1:0", params=FAST).start()
    cfg = load_config(None, ["web.port=0", "web.supervisor_port=0"])
    link = MavsdkVehicle(f"udpout://127.0.0.1:{sim.port}")
    st = syn.StationThread(bootstrap(cfg, vehicle=link, sim=sim, web=True)).start()
    try:
        wait_until(lambda: st.station.state.vehicle.connected and st.station.state.vehicle.home is not None,
                   "the station connected to the vehicle", 30.0)
        yield st
    finally:
        st.stop()
        sim.stop()
