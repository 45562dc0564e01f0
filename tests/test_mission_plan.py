"""A `.plan` written by QGroundControl itself (tests/data/qgc_survey.plan, see tests/data/README.md):
it imports, its survey's waypoints fly on the simulated vehicle, and saving it again writes the survey
back verbatim; the editor's own pieces (orbit ring, plan names) and bad input."""
import copy
import json
import math
from pathlib import Path

import pytest

from drivers.qgc_plan import PlanError, load_plan, plan_from_dict, plan_to_dict, save_plan
from drivers.vehicle import MissionItem, MissionPlan
from fusion.types import GeoPoint
from ui.mission_panel import MissionError, orbit_items, plan_file
from fusion.geodesy import geo_to_enu

REAL = Path(__file__).parent / "data" / "qgc_survey.plan"


def real_doc() -> dict:
    return json.loads(REAL.read_text())


def test_qgc_survey_plan_imports_with_the_surveys_waypoints():
    doc = real_doc()
    survey = [i for i in doc["mission"]["items"] if i.get("complexItemType") == "survey"]
    assert len(survey) == 1 and doc["groundStation"] == "QGroundControl"
    inner = survey[0]["TransectStyleComplexItem"]["Items"]
    plan = load_plan(REAL)
    # the camera's mode, then the survey's 12 stored items (8 waypoints, 4 camera trigger distances)
    assert len(plan.items) == 1 + len(inner) == 13
    assert plan.items[0].command == 530
    assert [i.command for i in plan.items[1:]] == [s["command"] for s in inner]
    assert [i.command for i in plan.items].count(16) == 8
    assert plan.items[1].latitude_deg == inner[0]["params"][4] and plan.items[1].altitude_m == 50
    assert plan.items[-1].command == 206 and plan.items[-1].params[0] == 0  # triggering off at the end
    assert plan.home.latitude_deg == pytest.approx(47.39801775617688)


def test_saving_it_again_keeps_the_survey_verbatim(tmp_path):
    plan = load_plan(REAL)
    out = save_plan(plan, tmp_path / "again.plan")
    doc, orig = json.loads(out.read_text()), real_doc()
    assert doc["mission"]["items"] == orig["mission"]["items"]  # the survey item as QGroundControl wrote it
    assert doc["mission"]["globalPlanAltitudeMode"] == orig["mission"]["globalPlanAltitudeMode"]
    assert doc["geoFence"] == orig["geoFence"] and doc["rallyPoints"] == orig["rallyPoints"]
    back = load_plan(out)
    assert [(i.command, i.latitude_deg, i.longitude_deg) for i in back.items] == \
        [(i.command, i.latitude_deg, i.longitude_deg) for i in plan.items]


def test_items_added_after_the_survey_follow_it_and_it_stays_whole(tmp_path):
    plan = load_plan(REAL)
    extra = MissionItem(16, 3, (0.0, 0.0, 0.0, float("nan")), 25.051, 121.549, 30.0)
    grown = MissionPlan(items=plan.items + (extra,), home=plan.home, extra=plan.extra)
    doc = plan_to_dict(grown)
    orig = real_doc()["mission"]["items"]
    assert doc["mission"]["items"][:len(orig)] == orig
    added = doc["mission"]["items"][-1]
    assert added["type"] == "SimpleItem" and added["params"][3] is None  # NaN is QGroundControl's null
    jump_ids = [i["doJumpId"] for i in orig if "doJumpId" in i] + [
        s["doJumpId"] for i in orig for s in i.get("TransectStyleComplexItem", {}).get("Items", [])]
    assert added["doJumpId"] == max(jump_ids) + 1
    assert len(plan_from_dict(doc).items) == 14


def test_a_survey_changed_here_is_written_as_the_waypoints_that_fly(tmp_path):
    plan = load_plan(REAL)
    moved = list(plan.items)
    moved[5] = MissionItem(16, 3, moved[5].params, moved[5].latitude_deg + 1e-4, moved[5].longitude_deg, 50.0)
    doc = plan_to_dict(MissionPlan(items=tuple(moved), home=plan.home, extra=plan.extra))
    assert all(i["type"] == "SimpleItem" for i in doc["mission"]["items"])  # no stale survey claiming else
    assert plan_from_dict(doc).items[5].latitude_deg == pytest.approx(moved[5].latitude_deg)


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d["mission"]["items"][1]["TransectStyleComplexItem"].pop("Items"), "has no stored items"),
    (lambda d: d["mission"]["items"][1]["TransectStyleComplexItem"]["Items"][0].update(params=[1, 2]),
     "must have 7 entries"),
    (lambda d: d.update(fileType="Mission"), "not a QGroundControl plan"),
])
def test_a_broken_survey_is_a_clear_error(tmp_path, mutate, message):
    doc = copy.deepcopy(real_doc())
    mutate(doc)
    with pytest.raises(PlanError, match=message):
        plan_from_dict(doc)


def test_orbit_ring_is_at_the_radius_with_the_camera_on_the_centre():
    origin = GeoPoint(47.3977, 8.5456, 488.0)
    items = orbit_items((10.0, -5.0), 15.0, 25.0, origin)
    assert items[0].command == 195 and items[-1].command == 197
    ring = items[1:-1]
    assert len(ring) == 13 and all(i.command == 16 and i.altitude_m == 25.0 for i in ring)
    c = geo_to_enu(origin, items[0].latitude_deg, items[0].longitude_deg)
    assert c == pytest.approx((10.0, -5.0), abs=0.01)
    for it in ring:
        e, n = geo_to_enu(origin, it.latitude_deg, it.longitude_deg)
        assert math.hypot(e - 10.0, n + 5.0) == pytest.approx(15.0, abs=0.05)
    assert (ring[0].latitude_deg, ring[0].longitude_deg) == pytest.approx((ring[-1].latitude_deg, ring[-1].longitude_deg))
    with pytest.raises(MissionError, match="radius"):
        orbit_items((0.0, 0.0), -3.0, 25.0, origin)


@pytest.mark.parametrize("name", ["../etc/passwd", "/tmp/x", "a/b", "", " ", "..", "x" * 100])  # bad input
def test_plan_names_never_leave_the_plans_folder(tmp_path, name):
    with pytest.raises(MissionError, match="not a plan name"):
        plan_file(tmp_path, name)


def test_plan_names_the_pilot_types(tmp_path):
    assert plan_file(tmp_path, "field 3.plan") == tmp_path / "field 3.plan"
    assert plan_file(tmp_path, " survey ") == tmp_path / "survey.plan"


def test_the_qgc_survey_flies_on_the_simulated_vehicle():
    """Uploaded over MAVSDK to a simulated vehicle at the plan's home: every item arrives, and the
    vehicle takes off (the plan has no take-off item: PX4 climbs to the first waypoint) and flies the
    survey's first waypoints (checked on the vehicle's own state)."""
    from _vehicle_harness import FAST, LoopThread, wait_until
    from drivers.mavsdk_vehicle import MavsdkVehicle
    from drivers.sim.vehicle import SimVehicle
    from fusion.geodesy import geo_to_enu

    plan = load_plan(REAL)
    lt = LoopThread()
    sim = SimVehicle("udpin://127.0.0.1:0", home=plan.home,
                     params={**FAST, "MPC_XY_CRUISE": 25.0, "MPC_Z_VEL_MAX_UP": 10.0}).start()
    link = MavsdkVehicle(f"udpout://127.0.0.1:{sim.port}")
    try:
        lt.run(link.connect(10.0))
        wait_until(lambda: link.state.gps_fix == "FIX_3D" and link.state.home is not None, "GPS fix and home")
        lt.run(link.upload_mission(plan), 60)
        assert [i.command for i in sim.mission] == [i.command for i in plan.items]
        lt.run(link.arm())
        lt.run(link.start_mission())
        # item 1 is the survey's first waypoint, 3 its second (2 sets the camera's trigger distance)
        wait_until(lambda: sim.mission_reached >= 3, "the survey's first two waypoints reached", 90,
                   show=lambda: (sim.mission_reached, round(sim.e), round(sim.n), round(sim.u)))
        area = [geo_to_enu(plan.home, i.latitude_deg, i.longitude_deg) for i in plan.items
                if i.command == 16]
        es, ns = zip(*area)
        e0, e1, n0, n1 = min(es), max(es), min(ns), max(ns)
        assert e0 - 20 < sim.e < e1 + 20 and n0 - 20 < sim.n < n1 + 20  # over the surveyed field
        assert sim.u == pytest.approx(50.0, abs=3.0)  # at the survey's altitude
    finally:
        try:
            lt.run(link.close(), 10)
        except Exception:
            pass
        sim.stop()
        lt.close()
