"""The station's drone-link stage, built by bootstrap(): state and bus kept current, the pilot's intents
flown through the link, alerts raised for link loss, GPS loss, low battery and refused commands."""
from __future__ import annotations

import asyncio
import copy
import io

import pytest

from _vehicle_harness import FAST, LoopThread, wait_until
from drivers.mavsdk_vehicle import MavsdkVehicle
from drivers.sim.vehicle import DEFAULT_HOME, SimVehicle, geo_to_enu
from fusion.types import Intent, VehicleState
from gcs.bootstrap import bootstrap
from gcs.config import DEFAULTS


class Running:
    def __init__(self, *, record_dir=None) -> None:
        self.lt = LoopThread()
        self.sim = SimVehicle("udpin://127.0.0.1:0", params=FAST).start()
        cfg = copy.deepcopy(DEFAULTS)
        cfg["vehicle"]["connect"] = f"udpout://127.0.0.1:{self.sim.port}"
        if record_dir is not None:
            cfg["record"]["dir"] = str(record_dir)
        self.out = io.StringIO()
        self.station = bootstrap(cfg, sim=self.sim, status_line=True, status_stream=self.out)
        self.alerts = []
        self.vehicle_items = []

        async def start():
            alerts = self.station.bus.subscribe("alert")
            vehicle = self.station.bus.subscribe("vehicle", maxsize=100)

            async def collect(sub, into):
                async for x in sub:
                    into.append(x)

            self._collectors = [asyncio.create_task(collect(alerts, self.alerts)),
                                asyncio.create_task(collect(vehicle, self.vehicle_items))]
            self.task = asyncio.create_task(self.station.run())

        self.lt.run(start())
        wait_until(lambda: self.state.connected and self.state.gps_fix == "FIX_3D" and self.state.home,
                   "the station connected")

    @property
    def state(self) -> VehicleState:
        return self.station.state.vehicle

    def intent(self, name: str, **args) -> None:
        self.lt.call(self.station.bus.publish, "intent", Intent(name, args, origin="test"))

    def kinds(self) -> list[str]:
        return [a.kind for a in self.alerts]

    def close(self) -> None:
        async def stop():
            self.station.stop()
            await asyncio.wait_for(self.task, 10)
            for c in self._collectors:
                c.cancel()

        try:
            self.lt.run(stop())
        finally:
            self.sim.stop()
            self.lt.close()


@pytest.fixture(scope="module")
def st():
    r = Running()
    yield r
    r.close()


def test_bootstrap_wires_the_link_from_config(st):
    assert isinstance(st.station.ctx.vehicle, MavsdkVehicle)
    assert st.station.ctx.sim_vehicle is st.sim
    wait_until(lambda: st.station.bus.published["vehicle"] > 5, "vehicle states on the bus")
    assert st.vehicle_items and isinstance(st.vehicle_items[-1], VehicleState)


def test_intents_fly_the_vehicle(st):
    st.intent("arm")
    wait_until(lambda: st.state.armed, "armed by intent")
    st.intent("takeoff", altitude_m=3.0)
    wait_until(lambda: st.state.relative_altitude_m > 2.6, "took off by intent")
    st.intent("goto", east_m=4.0, north_m=0.0, relative_altitude_m=3.0)
    wait_until(lambda: abs(st.sim.true_pose().east_m - 4.0) < 1.0, "went 4 m east by intent")
    st.intent("point_at", east_m=4.0, north_m=3.0)
    wait_until(lambda: st.state.gimbal_pitch_deg < -40, "gimbal pointed down at the target")
    st.intent("gimbal", pitch_deg=-90.0, yaw_deg=0.0)
    wait_until(lambda: st.state.gimbal_pitch_deg < -89, "gimbal at nadir")
    st.intent("hold")
    st.intent("not_a_vehicle_intent")  # others' intents are left alone
    st.intent("land")
    wait_until(lambda: not st.state.armed and st.state.landed_state == "on_ground", "landed by intent",
               show=lambda: (st.out.getvalue()[-1500:], st.sim.true_pose(), st.sim.flight_mode, st.kinds()))
    assert "command_failed" not in st.kinds()


def test_refused_and_malformed_intents_raise_command_failed(st):
    st.sim.deny("takeoff")
    st.intent("arm")
    wait_until(lambda: st.state.armed, "armed")
    n = len(st.alerts)
    st.intent("takeoff")
    wait_until(lambda: any(a.kind == "command_failed" and "takeoff" in a.message for a in st.alerts[n:]),
               "command_failed alert for the refused takeoff")
    st.intent("goto", east_m=1.0)  # no north_m
    wait_until(lambda: any(a.kind == "command_failed" and "goto" in a.message for a in st.alerts[n:]),
               "command_failed alert for the malformed goto")
    st.sim.faults.deny.clear()
    st.intent("disarm")
    wait_until(lambda: not st.state.armed, "disarmed")


def test_link_loss_alerted_and_restored(st):
    n = len(st.alerts)
    st.sim.stop_heartbeats(4.0)  # telemetry goes on: only the heartbeat tells a live link from a dead one
    wait_until(lambda: "link_lost" in st.kinds()[n:], "link_lost alert", timeout_s=3.9)  # before they resume
    assert not st.station.state.vehicle.connected
    st.intent("arm")  # while disconnected: a clear failure, not a hang
    wait_until(lambda: any(a.kind == "command_failed" and "down" in a.message for a in st.alerts[n:]),
               "command_failed while disconnected", timeout_s=2.0)
    wait_until(lambda: "link_restored" in st.kinds()[n:], "link_restored alert", timeout_s=8.0)
    assert st.state.connected
    wait_until(lambda: "LINK LOST" in st.out.getvalue(), "the status line showing the loss", timeout_s=1)


def test_gps_loss_and_low_battery_alerts(st):
    n = len(st.alerts)
    st.sim.lose_gps()
    wait_until(lambda: "gps_lost" in st.kinds()[n:], "gps_lost alert")
    st.sim.lose_gps(False)
    wait_until(lambda: st.state.gps_fix == "FIX_3D", "GPS back")
    st.sim.set_battery(15.0)
    wait_until(lambda: "low_battery" in st.kinds()[n:], "low_battery alert")
    st.sim.set_battery(None)


def test_status_line_printed_each_second(st):
    def lines():
        return [ln for ln in st.out.getvalue().splitlines() if ln.startswith("t=")]

    assert len(lines()) >= 3
    wait_until(lambda: "LINK OK" in lines()[-1] and "gps FIX_3D" in lines()[-1], "a fresh status line",
               timeout_s=3)
    assert "bat" in lines()[-1] and "disarmed" in lines()[-1]


def test_flight_script_flies_a_scenario_path(st):
    from types import SimpleNamespace

    from gcs.stages.vehicle import flight_script_stage

    point = SimpleNamespace(east_m=0.0, north_m=-8.0, up_m=4.0, yaw_deg=90.0, gimbal_pitch_deg=-30.0)
    st.station.ctx.flight_script = None
    st.station.ctx.pilot_control = None  # the earlier tests' intents were the pilot's

    async def start():
        return asyncio.create_task(flight_script_stage(st.station, duration_s=None, path=lambda t: point))

    task = st.lt.run(start())
    try:
        wait_until(lambda: (p := st.sim.true_pose()) and abs(p.north_m + 8.0) < 1.0 and abs(p.up_m - 4.0) < 0.5
                   and abs((p.yaw_deg - 90.0 + 180) % 360 - 180) < 3 and abs(p.gimbal_pitch_deg + 30) < 1,
                   "the drone at the path's point, heading and gimbal pitch", show=st.sim.true_pose)
        assert st.station.ctx.flight_script["took_off"]
        st.intent("hold")  # the pilot takes over ...
        wait_until(lambda: st.station.ctx.pilot_control, "the pilot's intent taken")
        point.north_m = 8.0  # ... so the path moving on no longer steers the drone
        wait_until(lambda: task.done(), "the path follower standing down")
        assert st.sim.true_pose().north_m < 0
        assert st.station.ctx.flight_script["pilot"] == "hold from test"
        assert any(a.kind == "pilot_control" and "script stopped" in a.message for a in st.alerts)
    finally:
        st.lt.call(task.cancel)
    st.intent("land")
    wait_until(lambda: not st.state.armed and st.state.landed_state == "on_ground", "landed")


def test_uploaded_mission_is_shown_on_the_map(st):
    from pathlib import Path

    plan = Path(__file__).resolve().parent.parent / "missions" / "demo_square.plan"
    st.intent("mission_upload", path=str(plan))
    wait_until(lambda: st.station.ctx.mission_enu_m, "the mission in the station context")
    pts = st.station.ctx.mission_enu_m
    # metres from the vehicle's home (set where it last armed); the plan takes off at DEFAULT_HOME
    e0, n0 = geo_to_enu(st.state.home, DEFAULT_HOME.latitude_deg, DEFAULT_HOME.longitude_deg)
    assert pts[0] == pytest.approx((e0, n0, 15.0), abs=0.1)
    assert sorted((round(e - e0), round(n - n0)) for e, n, _ in pts[1:]) == [(-30, -30), (-30, 30), (30, -30),
                                                                              (30, 30)]
    assert st.sim.mission and len(st.sim.mission) == 7  # and on board the vehicle
    st.intent("mission_upload", path="/nonexistent.plan")
    wait_until(lambda: any(a.kind == "command_failed" and "plan file not found" in a.message for a in st.alerts),
               "a clear failure for a missing plan")


def test_follow_aims_at_the_ground_the_person_was_placed_on(st):
    import numpy as np

    from fusion.types import CameraPose, Frame, TrackSnapshot

    person = TrackSnapshot("t1", (0.0, 0.0, 1.0, 1.0), 0.9, 5, 5, 0, None, (6.0, 8.0))
    # a rangefinder put the field 3 m below home (a take-off from a roof): the ROI goes there, not to home's plane
    cam = CameraPose(0.0, 0.0, 0.0, 10.0, 0.0, -45.0, 0.0, None, None, -3.0)
    frame = Frame(1, 0.0, 0.0, np.zeros((4, 4, 3), np.uint8), cam)

    def setup(tracks, frame):
        st.station.state.tracks, st.station.state.frame = tracks, frame

    st.lt.call(setup, [person], frame)
    try:
        st.intent("follow", track_id="t1")
        wait_until(lambda: st.sim.roi is not None, "the follow's ROI", show=lambda: st.kinds())
        e, n, u = st.sim.roi
        assert (e, n) == (pytest.approx(6.0, abs=0.05), pytest.approx(8.0, abs=0.05))
        assert u == pytest.approx(-3.0, abs=0.05)
    finally:
        st.intent("follow", track_id="")
        st.lt.call(setup, [], None)
