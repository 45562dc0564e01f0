"""Click -> MAVLink command at the vehicle: the pilot page's Vehicle tab in headless chromium, the
station with the simulated vehicle over MAVSDK/UDP. Each click is timed in the page (a capture-phase
listener, epoch ms), each command's arrival in the simulated vehicle's receive path (epoch ms, same
machine clock). Goal: median <= 200 ms."""
from __future__ import annotations

import argparse
import json
import statistics
import time

from gcs.lab.benchmarks._station import run_with_sim_vehicle

BUTTONS = (("Take photo", 2000), ("Set speed", 178))  # (button, the MAVLink command it sends)
CLICK_PROBE_JS = """window.__clicks = []; document.addEventListener('click', e => {
  const b = e.target.closest && e.target.closest('button');
  if (b) window.__clicks.push([b.innerText.trim(), performance.timeOrigin + performance.now()]); }, true);"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--clicks", type=int, default=20, help="clicks per button")
    p.add_argument("--gap", type=float, default=0.4, metavar="S", help="seconds between clicks")
    p.add_argument("--out", default=None, help="write the result as JSON here")


def _percentile(x: list[float], q: float) -> float:
    if not x:
        return float("nan")
    s = sorted(x)
    return s[min(len(s) - 1, int(round(q / 100 * (len(s) - 1))))]


def run(args: argparse.Namespace) -> int:
    arrived: list[tuple[int, float]] = []

    def time_commands(sim) -> None:
        on_command = sim.MESSAGES["COMMAND_LONG"]

        def timed_command(vehicle, m):  # the vehicle's receive path: stamp each command as it arrives
            arrived.append((m.command, time.time() * 1000.0))
            on_command(vehicle, m)

        # the vehicle routes messages by its table: this instance's table times the commands on their way in
        sim.MESSAGES = {**sim.MESSAGES, "COMMAND_LONG": timed_command, "COMMAND_INT": timed_command}

    return run_with_sim_vehicle("click-to-vehicle", args.cfg,
                                lambda st, sim: _clicks(args, st.station.ctx.web["pilot"].url, arrived),
                                prepare=time_commands)


def _clicks(args: argparse.Namespace, url: str, arrived: list[tuple[int, float]]) -> int:
    from gcs.lab.benchmarks import _browser as B

    lat: dict[str, list[float]] = {b: [] for b, _ in BUTTONS}
    with B.browser(viewport=(1280, 900)) as ctx:
        page = ctx.new_page()
        page.set_default_timeout(90_000)
        page.add_init_script(CLICK_PROBE_JS)
        page.goto(url)
        page.wait_for_selector("text=Select person", timeout=90_000)
        B.take_control(page, timeout_ms=90_000)
        page.get_by_role("tab", name="Vehicle").click()
        page.wait_for_timeout(1000)
        for k in range(args.clicks):
            for label, cmd in BUTTONS:
                n0 = len(arrived)
                page.get_by_role("button", name=label, exact=True).click()
                t_click = page.evaluate("window.__clicks[window.__clicks.length - 1][1]")
                end = time.monotonic() + 5.0
                got = None
                while got is None and time.monotonic() < end:
                    got = next((t for c, t in arrived[n0:] if c == cmd), None)
                    time.sleep(0.002)
                if got is not None:
                    lat[label].append(got - t_click)
                page.wait_for_timeout(args.gap * 1000)
    every = [x for v in lat.values() for x in v]
    result = {"clicks": len(every), "median_ms": round(statistics.median(every), 1) if every else None,
              "p95_ms": round(_percentile(every, 95), 1),
              "per_button_median_ms": {b: round(statistics.median(v), 1) for b, v in lat.items() if v},
              "lost": args.clicks * len(BUTTONS) - len(every), "goal_median_ms": 200.0}
    result["meets_goal"] = bool(every) and result["median_ms"] <= 200.0
    print(f"click -> MAVLink command at the vehicle, {result['clicks']} clicks "
          f"({', '.join(b for b, _ in BUTTONS)}): median {result['median_ms']} ms, p95 {result['p95_ms']} ms, "
          f"{result['lost']} lost; goal median <= 200 ms: {'met' if result['meets_goal'] else 'NOT met'}")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=2)
    return 0
