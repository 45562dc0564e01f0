"""A waypoint added while the vehicle flies its mission (the map's "add waypoint"), through the station's
drone-link stage, MAVSDK and the simulated PX4 vehicle: the mission is uploaded again with the new
waypoint before its RTL, and the vehicle carries on with the item it was flying (MISSION_SET_CURRENT
after the upload) instead of starting over from the take-off; the new waypoint is flown in its turn."""
from __future__ import annotations

import math
import threading
import time

import pytest

from _vehicle_harness import wait_until
from drivers.sim.vehicle import enu_to_geo
from drivers.vehicle import MissionItem, MissionPlan
from test_vehicle_station import Running


@pytest.fixture(scope="module")
def st():
    r = Running()
    yield r
    r.close()


def item(home, command: int, e: float = 0.0, n: float = 0.0, alt: float = 6.0) -> MissionItem:
    g = enu_to_geo(home, e, n, 0.0) if (e or n) else None
    return MissionItem(command, 3, (0.0, 0.0, 0.0, float("nan")), g.latitude_deg if g else 0.0,
                       g.longitude_deg if g else 0.0, alt)


class Track:
    """The vehicle's true position, sampled beside the test (what the pilot sees it fly)."""

    def __init__(self, sim) -> None:
        self.sim, self.points, self._stop = sim, [], threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(0.02):
            self.points.append((self.sim.e, self.sim.n))

    def stop(self) -> list[tuple[float, float]]:
        self._stop.set()
        self._thread.join(2)
        return self.points


def test_a_waypoint_added_in_flight_keeps_the_item_being_flown(st):
    sim, home = st.sim, st.sim.home
    st.sim.reset()
    wait_until(lambda: not st.state.armed and st.state.landed_state == "on_ground", "the vehicle on the ground")
    a, b, c = (0.0, 30.0), (30.0, 30.0), (30.0, 0.0)
    plan = MissionPlan(items=(item(home, 22), item(home, 16, *a), item(home, 16, *b), item(home, 16, *c),
                              item(home, 20)))
    st.intent("mission_upload", plan=plan)
    wait_until(lambda: len(sim.mission) == 5, "the mission on the vehicle")
    st.intent("arm")
    st.intent("mission_start")
    wait_until(lambda: sim.mission_reached == 1 and st.state.mission_current == 2, "A reached, flying to B", 40,
               show=lambda: (sim.mission_reached, st.state.mission_current, round(sim.e), round(sim.n)))
    time.sleep(0.5)  # well on the way from A to B
    new = enu_to_geo(home, -20.0, -20.0, 0.0)
    track = Track(sim)
    st.intent("add_waypoint", latitude_deg=new.latitude_deg, longitude_deg=new.longitude_deg, altitude_m=6.0)
    board = lambda: st.station.ctx.vehicle_board  # noqa: E731
    wait_until(lambda: board() is not None and any(r.intent == "add_waypoint" for r in board().results()),
               "the add_waypoint's outcome", 30)
    said = next(r for r in board().results() if r.intent == "add_waypoint")
    assert said.ok and "carrying on with item 3" in said.message, said.message
    assert [i.command for i in sim.mission] == [22, 16, 16, 16, 16, 20]  # the new waypoint before the RTL
    wait_until(lambda: sim.mission_reached >= 4, "B, C and the new waypoint flown", 60,
               show=lambda: (sim.mission_reached, st.state.mission_current, round(sim.e), round(sim.n)))
    points = track.stop()
    # never back towards A (a restart would fly take-off, then A): only further from it than when added
    start = math.dist(points[0], a)
    assert start > 3.0 and min(math.dist(p, a) for p in points) > start - 1.5, (start, points[:5])
    assert min(math.dist(p, b) for p in points) < 2.0 and min(math.dist(p, c) for p in points) < 2.0
    assert min(math.dist(p, (-20.0, -20.0)) for p in points) < 2.0
    st.intent("land")
    wait_until(lambda: sim.landed, "landed", 40)


def test_adding_a_waypoint_before_the_mission_starts_keeps_nothing(st):
    sim, home = st.sim, st.sim.home
    st.sim.reset()
    wait_until(lambda: not st.state.armed and st.state.landed_state == "on_ground", "the vehicle on the ground")
    st.station.ctx.mission_plan = None
    st.intent("mission_upload", plan=MissionPlan(items=(item(home, 22), item(home, 16, 0.0, 20.0), item(home, 20))))
    wait_until(lambda: len(sim.mission) == 3 and st.state.mission_total == 3, "the mission on the vehicle")
    n0 = len(sim.commands_seen)
    target = enu_to_geo(home, 10.0, 10.0, 0.0)
    st.intent("add_waypoint", latitude_deg=target.latitude_deg, longitude_deg=target.longitude_deg, altitude_m=6.0)
    wait_until(lambda: len(sim.mission) == 4, "the grown mission on the vehicle")
    board = st.station.ctx.vehicle_board
    wait_until(lambda: any(r.intent == "add_waypoint" and "waypoint 3 added" in r.message for r in board.results()),
               "the add_waypoint's outcome")
    assert "carrying on" not in board.results()[0].message and sim.mission_current == 0
    assert not [c for c in sim.commands_seen[n0:] if c[0] == 224]  # no DO_SET_MISSION_CURRENT
