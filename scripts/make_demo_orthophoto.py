"""Render the orthophoto of a scenario's field: the very texture the simulated camera films, seen from
straight above, as a JPEG with its world file (EPSG:4326), so the map under the demo is its field.

    python scripts/make_demo_orthophoto.py [--scenario demo] [--out missions/maps/demo_field.jpg]

The output is committed (missions/maps/); `gcs demo` draws it on the map unless `map.sources` says
otherwise. Re-run it when the scenario's field changes.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def render(scenario: str, out: Path, m_per_px: float = 0.1) -> Path:
    import cv2

    from drivers.sim.camera import Renderer
    from drivers.sim.scenario import load_scenario
    from drivers.sim.world import World
    from ui.model import EARTH_RADIUS_M

    sc = load_scenario(scenario)
    seed = World(sc).seed  # the demo's renderer: the same texture its camera films
    r = Renderer(sc.field_size_m, seed=seed, m_per_px=m_per_px)
    img = r.texture  # BGR, row 0 at the north edge, centred on the origin
    fe, fn = r.field_size_m
    west_m, north_m = -(fe / 2 + r.margin_m), fn / 2 + r.margin_m
    o = sc.origin
    lat0 = math.radians(o.latitude_deg)
    deg_e = math.degrees(m_per_px / (EARTH_RADIUS_M * math.cos(lat0)))  # one pixel east, in degrees
    deg_n = math.degrees(m_per_px / EARTH_RADIUS_M)
    # world file: the centre of the top-left pixel
    lon_c = o.longitude_deg + math.degrees((west_m + m_per_px / 2) / (EARTH_RADIUS_M * math.cos(lat0)))
    lat_c = o.latitude_deg + math.degrees((north_m - m_per_px / 2) / EARTH_RADIUS_M)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), img, [cv2.IMWRITE_JPEG_QUALITY, 85]):
        raise SystemExit(f"cannot write {out}")
    out.with_suffix(".jgw").write_text(f"{deg_e:.12e}\n0\n0\n{-deg_n:.12e}\n{lon_c:.10f}\n{lat_c:.10f}\n")
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="demo")
    p.add_argument("--out", type=Path, default=ROOT / "missions" / "maps" / "demo_field.jpg")
    p.add_argument("--m-per-px", type=float, default=0.1)
    a = p.parse_args(argv)
    print(render(a.scenario, a.out, a.m_per_px))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
