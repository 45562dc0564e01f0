"""Simulation scenarios: missions/scenarios/<name>.toml -> a validated, frozen Scenario.

A scenario says where (field size, origin), what the drone does (a hover point or a timed path of
camera poses), who is there (people with a build, clothes, a motion script and maybe a watch, with
a profile, a consent flag, a wrist and impairments) and, optionally, a generated crowd. The format
is documented in docs/simulation.md; every mistake in a file is reported as `file:line: what`.

Motion scripts are lists of short strings, one step each:

    "stand 5"                 stand for 5 s
    "walk 5,0 5,5"            walk through waypoints (east,north metres); "walk 5,0 speed=1.8"
    "jump 3"                  a burst of 3 jumps
    "fall" / "fall forward"   fall (forward|backward|left|right; random if not given)
    "lie 10"                  stay down 10 s (after a fall)
    "getup"                   stand up again
    "turn 90"                 turn in place to face 90 deg (clockwise from north)
    "at 30"                   wait (standing or lying) until t = 30 s, e.g. "at 30", "fall"
"""
from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from drivers.sim import human as H
from drivers.sim.imu import Impairments
from fusion.geodesy import enu_to_geo
from fusion.types import GeoPoint
from missions import SCENARIO_DIR  # a package, so an installed wheel has the scenarios too

try:  # the vehicle simulator owns the default home; fall back to its value if it is not importable
    from drivers.sim.vehicle import DEFAULT_HOME
except Exception:  # pragma: no cover
    DEFAULT_HOME = GeoPoint(47.3977, 8.5456, 488.0)

COLOURS_BGR: dict[str, tuple[int, int, int]] = {
    "red": (40, 40, 210), "blue": (200, 90, 30), "green": (60, 160, 40), "yellow": (40, 210, 230),
    "orange": (20, 130, 245), "purple": (150, 50, 130), "white": (235, 235, 235), "black": (35, 35, 35),
    "grey": (128, 128, 128), "cyan": (210, 200, 40), "pink": (180, 130, 245), "brown": (40, 75, 120),
    "navy": (90, 40, 20), "khaki": (110, 160, 185), "teal": (130, 130, 20), "maroon": (40, 30, 120),
    "lime": (50, 230, 160), "beige": (170, 200, 220),
}
SHIRTS = ("red", "blue", "yellow", "green", "orange", "purple", "white", "cyan", "pink", "lime", "teal", "maroon")
TROUSERS = ("navy", "black", "grey", "khaki", "brown", "beige")
NAMES = ("Ana", "Ben", "Chen", "Dara", "Eli", "Fatima", "Goran", "Hana", "Ivo", "Jon", "Kira", "Liam", "Mia",
         "Nils", "Omar", "Pia", "Quinn", "Rosa", "Sami", "Tara", "Umar", "Vera", "Wen", "Xavi", "Yara", "Zoe")
ROLES = ("rescuer", "medic", "firefighter", "police", "volunteer", "coordinator")


class ScenarioError(ValueError):
    """A scenario file is wrong; the message starts with `file:line:`."""


@dataclass(frozen=True, slots=True)
class WatchSpec:
    watch_id: str
    wrist: str = "left"
    consent: bool = True
    name: str | None = None
    age: int | None = None
    role: str | None = None
    impairments: Impairments = field(default_factory=Impairments)
    battery_pct: float = 80.0


@dataclass(frozen=True, slots=True)
class PersonSpec:
    person_id: str
    body: H.Body
    start_en_m: tuple[float, float]
    heading_deg: float
    script: tuple[H.Action, ...]
    shirt_bgr: tuple[int, int, int]
    trousers_bgr: tuple[int, int, int]
    watch: WatchSpec | None = None
    repeat: bool = False  # run the script again and again until the scenario ends


@dataclass(frozen=True, slots=True)
class DronePoint:
    """A camera pose the drone holds at t_s (linear, eased, between points)."""

    t_s: float
    east_m: float
    north_m: float
    up_m: float
    yaw_deg: float
    gimbal_pitch_deg: float


@dataclass(frozen=True, slots=True)
class Scenario:
    name: str
    description: str
    duration_s: float
    seed: int
    field_size_m: tuple[float, float]  # east x north extents, centred on the origin
    origin: GeoPoint
    drone: tuple[DronePoint, ...]
    people: tuple[PersonSpec, ...]
    path: str = ""
    hfov_deg: float | None = None
    wind: tuple[tuple[str, float], ...] = ()  # [vehicle] wind_* settings (drivers/sim/vehicle/flight.py Wind)

    @property
    def watches(self) -> tuple[WatchSpec, ...]:
        return tuple(p.watch for p in self.people if p.watch is not None)

    def person(self, person_id: str) -> PersonSpec:
        for p in self.people:
            if p.person_id == person_id:
                return p
        raise KeyError(person_id)

    def drone_geo(self, t_s: float = 0.0) -> tuple[GeoPoint, DronePoint]:
        """Where the drone should be at t (AMSL position from the scenario origin) and the local point,
        for flying the simulated vehicle there (goto / a mission) and pointing its gimbal."""
        d = self.drone_at(t_s)
        o = self.origin
        return enu_to_geo(o, d.east_m, d.north_m, d.up_m), d

    def drone_at(self, t_s: float) -> DronePoint:
        pts = self.drone
        if t_s <= pts[0].t_s or len(pts) == 1:
            return pts[0]
        for a, b in zip(pts[:-1], pts[1:]):
            if t_s <= b.t_s:
                w = (t_s - a.t_s) / max(b.t_s - a.t_s, 1e-9)
                w = w * w * (3 - 2 * w)
                dy = (b.yaw_deg - a.yaw_deg + 180) % 360 - 180
                return DronePoint(t_s, a.east_m + w * (b.east_m - a.east_m), a.north_m + w * (b.north_m - a.north_m),
                                  a.up_m + w * (b.up_m - a.up_m), (a.yaw_deg + w * dy) % 360,
                                  a.gimbal_pitch_deg + w * (b.gimbal_pitch_deg - a.gimbal_pitch_deg))
        last = pts[-1]
        return DronePoint(t_s, last.east_m, last.north_m, last.up_m, last.yaw_deg, last.gimbal_pitch_deg)


def _kind(path: Path) -> str:
    try:
        return str(tomllib.loads(path.read_text()).get("kind", "world"))
    except (OSError, tomllib.TOMLDecodeError):
        return "world"  # loading it will say what is wrong


def scenario_names(kind: str = "world") -> list[str]:
    """Scenario names in missions/scenarios/ of that kind ("world": simulated worlds; other files there,
    such as kind = "replay" for recorded data, belong to their own readers)."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml") if _kind(p) == kind)


ALIASES = {"default": "demo"}  # `gcs sim` / `gcs demo` with no --scenario


def scenario_path(name_or_path: str | Path) -> Path:
    name_or_path = ALIASES.get(str(name_or_path), name_or_path)
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.is_file():
        return p
    q = SCENARIO_DIR / f"{name_or_path}.toml"
    if not q.exists():
        raise ScenarioError(f"no scenario '{name_or_path}' (known: {', '.join(scenario_names())})")
    return q


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load and validate a scenario by name (missions/scenarios/NAME.toml) or path."""
    path = scenario_path(name_or_path)
    try:
        text = path.read_text()
    except OSError as e:
        raise ScenarioError(f"{path}: cannot read ({e.strerror})") from None
    return parse_scenario(text, str(path))


# ------------------------------------------------------------------ parsing with line numbers

class _Where:
    """Finds the line of a key or a string inside the TOML text, for error messages."""

    def __init__(self, text: str, path: str):
        self.lines = text.splitlines()
        self.path = path
        self.person_starts = [i for i, l in enumerate(self.lines) if re.match(r"\s*\[\[person\]\]", l)]

    def _block(self, person: int | None) -> tuple[int, int]:
        if person is None:
            end = self.person_starts[0] if self.person_starts else len(self.lines)
            return 0, end
        a = self.person_starts[person] if person < len(self.person_starts) else 0
        b = self.person_starts[person + 1] if person + 1 < len(self.person_starts) else len(self.lines)
        # a [[person]] block ends at the next top-level table that is not its own sub-table
        for i in range(a + 1, b):
            m = re.match(r"\s*\[+([^\]]+)\]", self.lines[i])
            if m and not m.group(1).strip().startswith("person"):
                return a, i
        return a, b

    def line(self, person: int | None = None, key: str | None = None, needle: str | None = None) -> int:
        a, b = self._block(person)
        for i in range(a, b):
            l = self.lines[i]
            if needle is not None and needle in l:
                return i + 1
            if needle is None and key is not None and re.match(rf"\s*{re.escape(key)}\s*=", l):
                return i + 1
        if key is not None:
            for i in range(a, b):
                if re.search(rf"\b{re.escape(key)}\b", self.lines[i]):
                    return i + 1
        return a + 1

    def error(self, msg: str, person: int | None = None, key: str | None = None, needle: str | None = None):
        return ScenarioError(f"{self.path}:{self.line(person, key, needle)}: {msg}")


def _num(v: Any, what: str, lo: float | None = None, hi: float | None = None) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{what} must be a number, got {v!r}")
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise ValueError(f"{what} must be within {lo}..{hi}, got {v}")
    return float(v)


def _pair(v: Any, what: str) -> tuple[float, float]:
    if not isinstance(v, (list, tuple)) or len(v) != 2:
        raise ValueError(f"{what} must be [east, north] in metres, got {v!r}")
    return _num(v[0], what), _num(v[1], what)


def _colour(v: Any, what: str) -> tuple[int, int, int]:
    if isinstance(v, str):
        if v not in COLOURS_BGR:
            raise ValueError(f"{what} '{v}' is not a known colour (known: {', '.join(sorted(COLOURS_BGR))})")
        return COLOURS_BGR[v]
    if isinstance(v, (list, tuple)) and len(v) == 3 and all(isinstance(c, int) and 0 <= c <= 255 for c in v):
        r, g, b = v
        return (b, g, r)  # files say RGB, the renderer draws BGR
    raise ValueError(f"{what} must be a colour name or [r, g, b] 0..255, got {v!r}")


def parse_step(step: str) -> H.Action:
    """One motion-script string -> an Action (ValueError with the reason if it is not one)."""
    if not isinstance(step, str) or not step.strip():
        raise ValueError(f"a script step must be a non-empty string, got {step!r}")
    words = step.split()
    verb, args = words[0].lower(), words[1:]
    kv = dict(a.split("=", 1) for a in args if "=" in a)
    pos = [a for a in args if "=" not in a]

    def one_number(name: str, lo: float, hi: float) -> float:
        if len(pos) != 1:
            raise ValueError(f"'{verb}' takes one number ({name}), e.g. '{verb} 5'")
        try:
            x = float(pos[0].rstrip("s"))
        except ValueError:
            raise ValueError(f"'{verb}': {name} must be a number, got '{pos[0]}'") from None
        return _num(x, f"'{verb}' {name}", lo, hi)

    if verb == "stand":
        return H.stand(one_number("seconds", 0, 86400))
    if verb == "lie":
        return H.lie(one_number("seconds", 0, 86400))
    if verb == "at":
        return H.until(one_number("time in s", 0, 86400))
    if verb == "turn":
        return H.turn(one_number("heading in degrees", -360, 360))
    if verb == "jump":
        if not pos:
            return H.jump(1)
        return H.jump(int(one_number("count", 1, 100)))
    if verb == "getup":
        if args:
            raise ValueError("'getup' takes no arguments")
        return H.getup()
    if verb == "fall":
        if len(args) > 1 or (args and args[0] not in H.FALL_DIRECTIONS):
            raise ValueError(f"'fall' takes one of {', '.join(H.FALL_DIRECTIONS)}, got '{' '.join(args)}'")
        return H.fall(args[0] if args else None)
    if verb == "walk":
        bad = set(kv) - {"speed"}
        if bad:
            raise ValueError(f"'walk' knows speed=, not {sorted(bad)[0]}=")
        if not pos:
            raise ValueError("'walk' needs at least one waypoint east,north, e.g. 'walk 5,0 5,5'")
        pts = []
        for w in pos:
            try:
                e, n = (float(x) for x in w.split(","))
            except ValueError:
                raise ValueError(f"'walk' waypoint '{w}' is not east,north (metres), e.g. 5,-2.5") from None
            pts.append((e, n))
        speed = None
        if "speed" in kv:
            try:
                speed = _num(float(kv["speed"]), "'walk' speed", 0.2, 4.0)
            except ValueError as e:
                raise ValueError(str(e) if "within" in str(e) else f"'walk' speed must be a number, got '{kv['speed']}'") from None
        return H.walk(*pts, speed_m_s=speed)
    raise ValueError(f"unknown step '{verb}' (known: stand walk jump fall lie getup turn at)")


_TOP = {"name", "kind", "description", "duration_s", "seed", "field", "drone", "impairments", "person", "crowd",
        "camera", "vehicle"}
# [vehicle]: the simulated vehicle's wind (steady speed, from where, gusts' size and time scale)
WIND_KEYS = {"wind_speed_m_s": (0.0, 30.0), "wind_from_deg": (-360.0, 360.0), "wind_gust_m_s": (0.0, 20.0),
             "wind_gust_s": (0.2, 120.0)}
_PERSON = {"id", "height_m", "speed_m_s", "gait_hz", "jump_speed_m_s", "arm_swing", "start", "heading_deg",
           "shirt", "trousers", "script", "watch", "repeat"}
_WATCH = {"id", "wrist", "consent", "name", "age", "role", "impairments", "battery_pct"}
_DRONE = {"east_m", "north_m", "up_m", "yaw_deg", "gimbal_pitch_deg", "path"}
_CROWD = {"count", "watches", "area_m", "seed", "off_field_watches", "impairments"}


def _unknown(d: dict, known: set, where: _Where, person: int | None, table: str) -> None:
    for k in d:
        if k not in known:
            raise where.error(f"unknown setting '{k}' in {table} (known: {', '.join(sorted(known))})", person, key=k)


def parse_scenario(text: str, path: str = "<scenario>") -> Scenario:
    """Parse and validate scenario TOML text. Errors are ScenarioError('path:line: ...')."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        m = re.search(r"line (\d+)", str(e))
        raise ScenarioError(f"{path}:{m.group(1) if m else 1}: not valid TOML: {e}") from None
    w = _Where(text, path)
    if data.get("kind", "world") != "world":
        raise w.error(f"this is a '{data['kind']}' scenario, not a simulated world (kind = \"world\"); "
                      "it is for its own reader", None, key="kind")
    _unknown(data, _TOP, w, None, "the scenario")

    def top(key, conv):
        try:
            return conv(data[key])
        except ValueError as e:
            raise w.error(str(e), None, key=key) from None

    name = str(data.get("name", Path(path).stem))
    duration = top("duration_s", lambda v: _num(v, "duration_s", 1, 86400)) if "duration_s" in data else 120.0
    seed = top("seed", lambda v: int(_num(v, "seed", 0, 2**31))) if "seed" in data else 0

    fld = data.get("field", {})
    if not isinstance(fld, dict):
        raise w.error("[field] must be a table", None, key="field")
    _unknown(fld, {"size_m", "origin"}, w, None, "[field]")
    try:
        size = _pair(fld.get("size_m", [40, 30]), "field size_m")
        if min(size) <= 0:
            raise ValueError("field size_m must be positive")
    except ValueError as e:
        raise w.error(str(e), None, key="size_m") from None
    origin = DEFAULT_HOME
    if "origin" in fld:
        o = fld["origin"]
        try:
            if not isinstance(o, dict) or not {"latitude_deg", "longitude_deg"} <= set(o):
                raise ValueError("field origin needs latitude_deg and longitude_deg")
            origin = GeoPoint(_num(o["latitude_deg"], "latitude_deg", -90, 90),
                              _num(o["longitude_deg"], "longitude_deg", -180, 180),
                              _num(o.get("altitude_m", 0.0), "altitude_m", -500, 9000))
        except ValueError as e:
            raise w.error(str(e), None, key="origin") from None

    cam = data.get("camera", {})
    hfov = None
    if cam:
        _unknown(cam, {"hfov_deg"}, w, None, "[camera]")
        try:
            hfov = _num(cam["hfov_deg"], "hfov_deg", 10, 170) if "hfov_deg" in cam else None
        except ValueError as e:
            raise w.error(str(e), None, key="hfov_deg") from None

    veh = data.get("vehicle", {})
    if not isinstance(veh, dict):
        raise w.error("[vehicle] must be a table", None, key="vehicle")
    _unknown(veh, set(WIND_KEYS), w, None, "[vehicle]")
    wind = []
    for key, (lo, hi) in WIND_KEYS.items():
        if key in veh:
            try:
                wind.append((key, _num(veh[key], key, lo, hi)))
            except ValueError as e:
                raise w.error(str(e), None, key=key) from None

    drone = _parse_drone(data.get("drone", {}), w, duration)
    base_imp = Impairments()
    if "impairments" in data:
        try:
            base_imp = Impairments.from_dict(data["impairments"]) if isinstance(data["impairments"], dict) else \
                Impairments.from_dict({"?": 0})
        except (ValueError, TypeError) as e:
            raise w.error(str(e), None, key="impairments") from None

    people: list[PersonSpec] = []
    plist = data.get("person", [])
    if not isinstance(plist, list):
        raise w.error("person must be [[person]] tables", None, key="person")
    for i, pd in enumerate(plist):
        people.append(_parse_person(pd, i, w, base_imp, seed, duration))
    if "crowd" in data:
        people += _crowd(data["crowd"], w, base_imp, seed, duration, size, len(people))
    ids = [p.person_id for p in people]
    for i, pid in enumerate(ids):
        if ids.index(pid) != i:
            raise w.error(f"person id '{pid}' is used twice", i if i < len(plist) else None, needle=f'"{pid}"')
    wids = [p.watch.watch_id for p in people if p.watch]
    for wid in wids:
        if wids.count(wid) > 1:
            raise w.error(f"watch id '{wid}' is worn by two people", None, needle=f'"{wid}"')
    sc = Scenario(name=name, description=str(data.get("description", "")), duration_s=duration, seed=seed,
                  field_size_m=size, origin=origin, drone=drone, people=tuple(people), path=path, hfov_deg=hfov,
                  wind=tuple(wind))
    # the scripts must run: simulate each once (cheap at a low rate) to surface impossible steps
    for i, p in enumerate(sc.people[: len(plist)]):
        try:
            H.simulate_person(p.script, body=p.body, start_en_m=p.start_en_m, heading_deg=p.heading_deg,
                              rate_hz=20.0, seed=0)
        except ValueError as e:
            m = re.match(r"script step (\d+)", str(e))
            k = int(m.group(1)) - 1 if m else 0
            raw = plist[i].get("script", [])
            needle = f'"{raw[k]}"' if k < len(raw) else None
            raise w.error(f"person '{p.person_id}': {e}", i, key="script", needle=needle) from None
    return sc


def _parse_drone(d: Any, w: _Where, duration: float) -> tuple[DronePoint, ...]:
    if not isinstance(d, dict):
        raise w.error("[drone] must be a table", None, key="drone")
    _unknown(d, _DRONE, w, None, "[drone]")

    def point(p: dict, t: float) -> DronePoint:
        for k in p:
            if k not in _DRONE - {"path"} | {"t_s"}:
                raise w.error(f"unknown setting '{k}' in [drone] (known: east_m, north_m, up_m, yaw_deg, "
                              f"gimbal_pitch_deg, t_s)", None, key=k)
        try:
            return DronePoint(_num(p.get("t_s", t), "t_s", 0, 86400), _num(p.get("east_m", 0.0), "east_m"),
                              _num(p.get("north_m", -15.0), "north_m"), _num(p.get("up_m", 12.0), "up_m", 0.5, 500),
                              _num(p.get("yaw_deg", 0.0), "yaw_deg", -360, 360) % 360,
                              _num(p.get("gimbal_pitch_deg", -45.0), "gimbal_pitch_deg", -90, 30))
        except ValueError as e:
            key = str(e).split()[0]
            raise w.error(f"[drone]: {e}", None, key=key) from None

    if "path" in d:
        if not isinstance(d["path"], list) or not d["path"]:
            raise w.error("drone path must be [[drone.path]] tables", None, key="path")
        pts = [point(p, 0.0) for p in d["path"]]
        for a, b in zip(pts[:-1], pts[1:]):
            if b.t_s <= a.t_s:
                raise w.error(f"drone path times must increase ({a.t_s} then {b.t_s})", None, key="t_s",
                              needle=f"t_s = {b.t_s:g}")
        return tuple(pts)
    return (point(d, 0.0),)


def _parse_person(pd: Any, i: int, w: _Where, base_imp: Impairments, seed: int, duration: float) -> PersonSpec:
    if not isinstance(pd, dict):
        raise w.error("each [[person]] must be a table", i)
    _unknown(pd, _PERSON, w, i, "[[person]]")
    pid = pd.get("id", f"p{i + 1}")
    if not isinstance(pid, str) or not re.fullmatch(r"[A-Za-z0-9_.-]{1,32}", pid):
        raise w.error(f"person id must be 1-32 of A-Z a-z 0-9 _ . -, got {pid!r}", i, key="id")

    def get(key, conv, default):
        if key not in pd:
            return default
        try:
            return conv(pd[key])
        except (ValueError, TypeError) as e:
            raise w.error(f"person '{pid}': {e}", i, key=key) from None

    rng = np.random.default_rng([seed, i, 99])
    try:
        body = H.Body(height_m=get("height_m", lambda v: _num(v, "height_m"), float(rng.uniform(1.6, 1.9))),
                      speed_m_s=get("speed_m_s", lambda v: _num(v, "speed_m_s"), float(rng.uniform(1.1, 1.5))),
                      gait_hz=get("gait_hz", lambda v: _num(v, "gait_hz"), float(rng.uniform(0.85, 1.05))),
                      jump_speed_m_s=get("jump_speed_m_s", lambda v: _num(v, "jump_speed_m_s"),
                                         float(rng.uniform(1.8, 2.4))),
                      arm_swing=get("arm_swing", lambda v: _num(v, "arm_swing", 0, 2), float(rng.uniform(0.5, 0.9))))
    except ValueError as e:
        key = str(e).split()[0]
        raise w.error(f"person '{pid}': {e}", i, key=key) from None
    start = get("start", lambda v: _pair(v, "start"), (0.0, 0.0))
    heading = get("heading_deg", lambda v: _num(v, "heading_deg", -360, 360) % 360, 0.0)
    shirt = get("shirt", lambda v: _colour(v, "shirt"), COLOURS_BGR[SHIRTS[i % len(SHIRTS)]])
    trousers = get("trousers", lambda v: _colour(v, "trousers"), COLOURS_BGR[TROUSERS[i % len(TROUSERS)]])
    raw = pd.get("script", [f"stand {duration:g}"])
    if not isinstance(raw, list):
        raise w.error(f"person '{pid}': script must be a list of steps, e.g. [\"stand 5\", \"walk 3,0\"]", i,
                      key="script")
    steps = []
    for s in raw:
        try:
            steps.append(parse_step(s))
        except ValueError as e:
            raise w.error(f"person '{pid}' script step '{s}': {e}", i, key="script",
                          needle=f'"{s}"' if isinstance(s, str) else None) from None
    watch = None
    if "watch" in pd:
        watch = _parse_watch(pd["watch"], pid, i, w, base_imp)
    repeat = pd.get("repeat", False)
    if not isinstance(repeat, bool):
        raise w.error(f"person '{pid}': repeat must be true or false, got {repeat!r}", i, key="repeat")
    return PersonSpec(pid, body, start, heading, tuple(steps), shirt, trousers, watch, repeat)


def _parse_watch(wd: Any, pid: str, i: int, w: _Where, base_imp: Impairments) -> WatchSpec:
    if not isinstance(wd, dict):
        raise w.error(f"person '{pid}': watch must be a table ([person.watch])", i, key="watch")
    _unknown(wd, _WATCH, w, i, "[person.watch]")
    wid = wd.get("id")
    if not isinstance(wid, str) or not re.fullmatch(r"[A-Za-z0-9_.-]{1,32}", wid):
        raise w.error(f"person '{pid}': watch id must be 1-32 of A-Z a-z 0-9 _ . -, got {wid!r}", i, key="id")
    wrist = wd.get("wrist", "left")
    if wrist not in ("left", "right"):
        raise w.error(f"watch '{wid}': wrist must be left or right, got {wrist!r}", i, key="wrist")
    consent = wd.get("consent", False)
    if not isinstance(consent, bool):
        raise w.error(f"watch '{wid}': consent must be true or false, got {consent!r}", i, key="consent")
    age = wd.get("age")
    if age is not None and (isinstance(age, bool) or not isinstance(age, int) or not 0 < age < 130):
        raise w.error(f"watch '{wid}': age must be a whole number of years, got {age!r}", i, key="age")
    for k in ("name", "role"):
        if k in wd and not isinstance(wd[k], str):
            raise w.error(f"watch '{wid}': {k} must be text", i, key=k)
    imp = base_imp
    if "impairments" in wd:
        try:
            if not isinstance(wd["impairments"], dict):
                raise ValueError("impairments must be a table")
            imp = base_imp.merged(wd["impairments"])
        except (ValueError, TypeError) as e:
            bad = re.search(r"'(\w+)'|(\w+) must", str(e))
            raise w.error(f"watch '{wid}': {e}", i, key=(bad.group(1) or bad.group(2)) if bad else "impairments") from None
    try:
        battery = _num(wd.get("battery_pct", 80.0), "battery_pct", 0, 100)
    except ValueError as e:
        raise w.error(f"watch '{wid}': {e}", i, key="battery_pct") from None
    return WatchSpec(wid, wrist, consent, wd.get("name"), age, wd.get("role"), imp, battery)


def _crowd(cd: Any, w: _Where, base_imp: Impairments, seed: int, duration: float, size: tuple[float, float],
           n_before: int) -> list[PersonSpec]:
    """Generated people who wander the field: walking between random points, standing, a few jumps,
    rare falls. Deterministic for the scenario's seed."""
    if not isinstance(cd, dict):
        raise w.error("[crowd] must be a table", None, key="crowd")
    _unknown(cd, _CROWD, w, None, "[crowd]")
    try:
        count = int(_num(cd.get("count", 20), "count", 0, 500))
        n_w = int(_num(cd.get("watches", count // 2), "watches", 0, count))
        off = int(_num(cd.get("off_field_watches", 0), "off_field_watches", 0, 100))
        area = cd.get("area_m", [-size[0] / 2, -size[1] / 2, size[0] / 2, size[1] / 2])
        if not (isinstance(area, list) and len(area) == 4 and area[0] < area[2] and area[1] < area[3]):
            raise ValueError("area_m must be [east_min, north_min, east_max, north_max]")
        area = [_num(a, "area_m") for a in area]
        imp = base_imp.merged(cd["impairments"]) if "impairments" in cd else base_imp
    except (ValueError, TypeError) as e:
        key = next((k for k in ("count", "watches", "off_field_watches", "area_m", "impairments") if k in str(e)), "crowd")
        raise w.error(f"[crowd]: {e}", None, key=key) from None
    rng = np.random.default_rng([seed, int(cd.get("seed", 0)), 17])
    people = []
    watch_idx = set(rng.choice(count, n_w, replace=False).tolist()) if n_w else set()
    for k in range(count + off):
        off_field = k >= count
        r = np.random.default_rng([seed, int(cd.get("seed", 0)), k])
        body = H.Body(height_m=float(r.uniform(1.5, 1.95)), speed_m_s=float(r.uniform(0.9, 1.6)),
                      gait_hz=float(r.uniform(0.8, 1.1)), jump_speed_m_s=float(r.uniform(1.6, 2.5)),
                      arm_swing=float(r.uniform(0.4, 1.0)))
        if off_field:  # a watch whose wearer is never in the camera's view: well outside the field
            ang = r.uniform(0, 2 * np.pi)
            c = np.array([np.cos(ang), np.sin(ang)]) * (max(size) * 1.5 + 60)
            lo, hi = c - 10, c + 10
        else:
            lo, hi = np.array(area[:2]), np.array(area[2:])
        pos = r.uniform(lo, hi)
        start = (float(pos[0]), float(pos[1]))
        script: list[H.Action] = [H.stand(float(r.uniform(0.5, 4)))]
        t = 0.0
        while t < duration:
            u = r.random()
            if u < 0.55:
                pts = [tuple(map(float, r.uniform(lo, hi))) for _ in range(int(r.integers(1, 4)))]
                d = sum(float(np.hypot(*(np.subtract(b, a)))) for a, b in zip([tuple(pos)] + pts[:-1], pts))
                pos = np.array(pts[-1])
                script.append(H.walk(*pts))
                t += d / body.speed_m_s + 0.7
            elif u < 0.85:
                s = float(r.uniform(2, 10))
                script.append(H.stand(s))
                t += s
            elif u < 0.95:
                c = int(r.integers(1, 5))
                script.append(H.jump(c))
                t += 1.4 * c
            else:
                s = float(r.uniform(3, 10))
                script += [H.fall(), H.lie(s), H.getup()]
                t += s + 5
        watch = None
        if k in watch_idx or off_field:
            wi = r.integers(0, 10**6)
            watch = WatchSpec(f"c{k + 1:03d}w", wrist="left" if r.random() < 0.8 else "right",
                              consent=bool(r.random() < 0.8), name=NAMES[int(wi) % len(NAMES)],
                              age=int(r.integers(19, 65)), role=ROLES[int(wi) % len(ROLES)],
                              impairments=imp.merged({"clock_offset_s": float(r.uniform(-3, 3)),
                                                      "clock_drift_ppm": float(r.uniform(-50, 50))}),
                              battery_pct=float(r.uniform(20, 100)))
        people.append(PersonSpec(f"c{k + 1:03d}", body, start, float(r.uniform(0, 360)), tuple(script),
                                 COLOURS_BGR[SHIRTS[(n_before + k) % len(SHIRTS)]],
                                 COLOURS_BGR[TROUSERS[(n_before + k * 5) % len(TROUSERS)]], watch))
    return people


__all__ = ["Scenario", "PersonSpec", "WatchSpec", "DronePoint", "ScenarioError", "load_scenario",
           "parse_scenario", "parse_step", "scenario_names", "scenario_path", "SCENARIO_DIR", "COLOURS_BGR"]
