"""Gamepad sticks -> MANUAL_CONTROL at the vehicle: the pilot page in headless chromium with one
gamepad (an init script gives `navigator.getGamepads()` a pad held fully forward: chromium headless
has no device), the station with the simulated vehicle over MAVSDK/UDP, hovering. Counts the stick
messages where they leave the page (its websocket's send), where the station's stick link takes
them, and where MANUAL_CONTROL reaches the vehicle; reports each one's median rate, its 5th
percentile (from the 95th-percentile gap) and the gaps over the 0.5 s dead-man (each one a hold).
Goal: 20-50 Hz at the vehicle."""
from __future__ import annotations

import argparse
import json
import statistics
import time

from gcs.lab.benchmarks._station import run_with_sim_vehicle

PAD_JS = """window.__sent = [];
Object.defineProperty(navigator, 'getGamepads', {configurable: true, value: () => [{
  id: 'bench pad', index: 0, connected: true, mapping: 'standard', timestamp: performance.now(),
  axes: [0, 0, 0, -1], buttons: []}]});
const _send = WebSocket.prototype.send;
WebSocket.prototype.send = function (d) {
  if (typeof d === 'string' && d.includes('"sticks"')) window.__sent.push(performance.now() / 1000);
  return _send.call(this, d); };
null;"""
DEAD_MAN_S = 0.5


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seconds", type=float, default=10.0, help="how long the stick is held forward")
    p.add_argument("--no-3d", action="store_true", help="untick the page's Live 3D map (software WebGL)")
    p.add_argument("--out", default=None, help="write the result as JSON here")


def _rates(times: list[float]) -> dict:
    gaps = sorted(b - a for a, b in zip(times, times[1:]))
    if not gaps:
        return {"messages": len(times)}
    p95 = gaps[min(len(gaps) - 1, int(round(0.95 * (len(gaps) - 1))))]
    return {"messages": len(times), "median_hz": round(1.0 / statistics.median(gaps), 1),
            "p5_hz": round(1.0 / p95, 1), "max_gap_s": round(gaps[-1], 3),
            "gaps_over_dead_man": sum(g > DEAD_MAN_S for g in gaps)}


def run(args: argparse.Namespace) -> int:
    return run_with_sim_vehicle("gamepad-rate", args.cfg,
                                lambda st, sim: _hold_forward(args, st.station.ctx.web["pilot"], sim))


def _hold_forward(args: argparse.Namespace, view, sim) -> int:
    from gcs.lab.benchmarks import _browser as B
    from ui import gamepad

    at_link: list[float] = []
    with B.browser(viewport=(1280, 900)) as ctx:
        page = ctx.new_page()
        page.set_default_timeout(90_000)
        page.goto(view.url)
        page.wait_for_selector("text=Select person", timeout=90_000)
        B.take_control(page, timeout_ms=90_000)
        if args.no_3d:
            page.get_by_text("Live 3D map").click()
        panel = next(iter(view.pages.values())).vehicle_panel
        panel.send("arm")
        panel.send("takeoff", altitude_m=5.0)
        end = time.monotonic() + 60
        while not (sim.u > 4.5 and sim.flight_mode == "HOLD"):
            if time.monotonic() > end:
                print("gamepad-rate: the vehicle did not take off")
                return 1
            time.sleep(0.1)
        # the stick link's side: every stick message the station took from the page
        took = gamepad.GamepadLine._sticks

        def timed(line, msg):
            at_link.append(time.monotonic())
            return took(line, msg)

        gamepad.GamepadLine._sticks = timed
        c0 = sim.sticks.count
        try:
            page.evaluate(PAD_JS)
            page.wait_for_timeout(args.seconds * 1000)
            sent = page.evaluate("window.__sent")
            page.evaluate("Object.defineProperty(navigator, 'getGamepads', {value: () => []})")
        finally:
            gamepad.GamepadLine._sticks = took
        n = sim.sticks.count - c0
        at_vehicle = list(sim.sticks.arrivals)[-n:] if n else []
        panel.send("land")
    result = {"seconds": args.seconds, "live_3d": not args.no_3d, "page": _rates(sent),
              "station": _rates(at_link), "vehicle": _rates(at_vehicle), "goal_hz": [20, 50]}
    result["meets_goal"] = 20.0 <= result["vehicle"].get("median_hz", 0.0) <= 50.0
    for where in ("page", "station", "vehicle"):
        r = result[where]
        print(f"{where:8s} {r['messages']:4d} stick messages, median {r.get('median_hz')} Hz, "
              f"p5 {r.get('p5_hz')} Hz, max gap {r.get('max_gap_s')} s, "
              f"{r.get('gaps_over_dead_man')} gap(s) over the {DEAD_MAN_S} s dead-man")
    print(f"goal 20-50 Hz at the vehicle: {'met' if result['meets_goal'] else 'NOT met'}")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=2)
    return 0
