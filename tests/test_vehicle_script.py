"""A scripted flight never fights the pilot: against the simulated vehicle over MAVSDK, the pilot's
first command (or a flight mode the script did not set) stops the script for good, with an alert, and
`--duration` then ends nothing under a flying pilot - no landing, the station stays up until they land."""
from __future__ import annotations

import asyncio
import copy
import functools
import io

from _vehicle_harness import FAST, LoopThread, wait_until
from drivers.sim.vehicle import SimVehicle
from fusion.types import Intent
from gcs.bootstrap import bootstrap
from gcs.config import DEFAULTS
from gcs.stages.vehicle import duration_stage

NAV_LAND, DO_REPOSITION = 21, 192


class Flight:
    """A station with the demo's flight script (and, with a duration, the duration stage) on a sim."""

    def __init__(self, *, duration_s: float | None = None, path=None) -> None:
        self.lt = LoopThread()
        self.sim = SimVehicle("udpin://127.0.0.1:0", params=FAST).start()
        cfg = copy.deepcopy(DEFAULTS)
        cfg["vehicle"]["connect"] = f"udpout://127.0.0.1:{self.sim.port}"
        self.out = io.StringIO()
        extra = [] if duration_s is None else [("duration", functools.partial(duration_stage, duration_s=duration_s,
                                                                              stream=self.out))]
        self.station = bootstrap(cfg, sim=self.sim, status_line=True, status_stream=self.out, flight_script=True,
                                 duration_s=duration_s, flight_path=path, extra_stages=extra)
        self.alerts = []

        async def start():
            sub = self.station.bus.subscribe("alert")

            async def collect():
                async for a in sub:
                    self.alerts.append(a)

            self._collector = asyncio.create_task(collect())
            self.task = asyncio.create_task(self.station.run())

        self.lt.run(start())

    @property
    def state(self):
        return self.station.state.vehicle

    @property
    def script(self) -> dict:
        return self.station.ctx.flight_script or {}

    def intent(self, name: str, **args) -> None:
        self.lt.call(self.station.bus.publish, "intent", Intent(name, args, origin="web"))

    def commands(self, cmd: int) -> int:
        return sum(1 for c, *_ in list(self.sim.commands_seen) if c == cmd)

    def close(self) -> None:
        async def stop():
            self.station.stop()
            await asyncio.wait_for(self.task, 10)
            self._collector.cancel()

        try:
            self.lt.run(stop())
        finally:
            self.sim.stop()
            self.lt.close()


def test_pilot_command_stops_the_script_and_duration_never_lands_a_piloted_drone():
    f = Flight(duration_s=14.0)
    try:
        wait_until(lambda: f.script.get("took_off"), "the script's takeoff", timeout_s=20)
        f.intent("hold")  # the pilot takes over from the web view
        wait_until(lambda: any(a.kind == "pilot_control" for a in f.alerts), "the pilot_control alert")
        alert = next(a for a in f.alerts if a.kind == "pilot_control")
        assert "pilot has control, script stopped" in alert.message and "hold from web" in alert.message
        wait_until(lambda: f.script["pilot"] == "hold from web", "the script standing down")
        # the script would have landed at ~7 s and the duration is up at 14 s: the drone stays up
        wait_until(lambda: f.station.clock.now() > 15.5, "the end of --duration", timeout_s=20)
        assert f.state.in_air and f.state.relative_altitude_m > 1.5 and f.sim.flight_mode == "HOLD"
        assert f.commands(NAV_LAND) == 0, "the script landed a piloted drone"
        assert not f.task.done(), "the station quit under a flying pilot"
        assert "stays up until it has landed and disarmed" in f.out.getvalue()
        status = [ln for ln in f.out.getvalue().splitlines() if ln.startswith("t=")]
        assert "PILOT HAS CONTROL (flight script stopped)" in status[-1]
        f.intent("land")  # the pilot lands: then the station ends as --duration asked
        wait_until(lambda: f.task.done(), "the station stopping once the pilot has landed", timeout_s=20,
                   show=lambda: (f.state, f.out.getvalue()[-400:]))
        assert not f.sim.armed and f.sim.true_pose().up_m < 0.1
        assert f.commands(NAV_LAND) == 1  # the pilot's
    finally:
        f.close()


def test_a_mode_change_the_script_did_not_ask_for_hands_control_to_the_pilot():
    from types import SimpleNamespace

    point = SimpleNamespace(east_m=6.0, north_m=0.0, up_m=4.0, yaw_deg=90.0, gimbal_pitch_deg=-30.0)
    f = Flight(path=lambda t: point)
    try:
        wait_until(lambda: abs(f.sim.true_pose().east_m - 6.0) < 1.0 and f.script.get("took_off"),
                   "the script flying its path", timeout_s=25, show=f.sim.true_pose)
        f.sim.switch_mode("POSCTL")  # the RC pilot flips the mode switch
        wait_until(lambda: any(a.kind == "pilot_control" for a in f.alerts), "the pilot_control alert")
        alert = next(a for a in f.alerts if a.kind == "pilot_control")
        assert "POSCTL" in alert.message and "not set by the script" in alert.message
        gotos = f.commands(DO_REPOSITION)
        point.east_m = -6.0  # the path moves on; a script still flying would fly there (and leave POSCTL)
        wait_until(lambda: f.station.clock.now() > f.station.ctx.pilot_control["t_s"] + 3.0, "3 s more")
        assert f.commands(DO_REPOSITION) == gotos and f.sim.flight_mode == "POSCTL"
        assert f.sim.true_pose().east_m > 4.0
    finally:
        f.close()


def test_the_script_lands_by_itself_when_nobody_takes_over():
    f = Flight(duration_s=14.0)
    try:
        wait_until(lambda: f.task.done(), "the station ending at --duration", timeout_s=25,
                   show=lambda: (f.script, f.out.getvalue()[-400:]))
        assert f.script["took_off"] and f.script["landed"] and f.script["pilot"] is None
        assert not any(a.kind == "pilot_control" for a in f.alerts)
        assert f.commands(NAV_LAND) == 1
    finally:
        f.close()


def test_the_plan_flight_stands_down_for_the_pilot_and_the_station_waits_for_the_landing():
    from pathlib import Path

    from drivers.qgc_plan import load_plan
    from gcs.commands._fly_plan import fly_plan_stage

    plan = load_plan(Path(__file__).resolve().parent.parent / "missions" / "demo_square.plan")
    outcome: dict = {}
    lt = LoopThread()
    sim = SimVehicle("udpin://127.0.0.1:0", params=FAST).start()
    cfg = copy.deepcopy(DEFAULTS)
    cfg["vehicle"]["connect"] = f"udpout://127.0.0.1:{sim.port}"
    station = bootstrap(cfg, sim=sim, extra_stages=[("plan", functools.partial(
        fly_plan_stage, plan=plan, outcome=outcome, timeout_s=120.0))])
    alerts: list = []

    async def start():
        sub = station.bus.subscribe("alert")

        async def collect():
            async for a in sub:
                alerts.append(a)

        return asyncio.create_task(collect()), asyncio.create_task(station.run())

    collector, task = lt.run(start())
    try:
        wait_until(lambda: sim.flight_mode == "MISSION" and sim.mission_current >= 2, "the plan under way",
                   timeout_s=40)
        lt.call(station.bus.publish, "intent", Intent("hold", {}, origin="web"))
        wait_until(lambda: outcome.get("pilot") == "hold from web", "the plan flight standing down")
        assert any(a.kind == "pilot_control" and "plan flight" in a.subject for a in alerts)
        reached = sim.mission_current
        wait_until(lambda: station.clock.now() > station.ctx.pilot_control["t_s"] + 4.0, "4 s more")
        assert sim.flight_mode == "HOLD" and sim.mission_current == reached and not sim.landed
        assert not task.done(), "the station quit under a flying pilot"
        lt.call(station.bus.publish, "intent", Intent("land", {}, origin="web"))
        wait_until(lambda: task.done(), "the station stopping once the pilot has landed", timeout_s=30)
        assert not sim.armed and outcome["ok"] is False
    finally:
        async def stop():
            station.stop()
            await asyncio.wait_for(task, 10)
            collector.cancel()

        try:
            lt.run(stop())
        finally:
            sim.stop()
            lt.close()


def test_a_flicker_of_mode_is_not_a_takeover_but_a_held_one_and_a_disarm_are():
    import dataclasses

    from fusion.types import VehicleState
    from gcs.stages.vehicle import PilotHasControl, ScriptedFlight
    from gcs.station import Station

    async def main():
        st = Station(copy.deepcopy(DEFAULTS))
        held = VehicleState(connected=True, armed=True, flight_mode="HOLD", in_air=True)
        st.state.vehicle = dataclasses.replace(held, flight_mode="POSCTL")
        script = ScriptedFlight(st, "test script", grace_s=2.0)
        watch = asyncio.create_task(script.watch(period_s=0.02))
        await asyncio.sleep(0.1)
        assert not script.stopped  # before its first command, whatever mode the vehicle is in is fine
        st.state.vehicle = held
        script.expect("HOLD", armed=True)
        st.state.vehicle = dataclasses.replace(held, flight_mode="RTL")
        await asyncio.sleep(0.1)  # a flicker (a mode on its way, a stale telemetry frame)
        st.state.vehicle = held
        await asyncio.sleep(0.5)
        assert not script.stopped
        st.state.vehicle = dataclasses.replace(held, connected=False, flight_mode="UNKNOWN")  # link down: no verdict
        await asyncio.sleep(2.5)
        assert not script.stopped
        st.state.vehicle = dataclasses.replace(held, armed=False)
        while not script.stopped:
            await asyncio.sleep(0.05)
        assert st.ctx.pilot_control["reason"] == "the vehicle disarmed, not by the script"
        try:
            script.check()
            raise AssertionError("the script may still command")
        except PilotHasControl:
            pass
        await watch
        script.close()

    asyncio.run(main())
