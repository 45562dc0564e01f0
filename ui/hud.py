"""The pilot's HUD under the video: attitude indicator, vertical speed, distance and bearing to home,
flight time, GPS fix and satellites, radio RSSI, battery with an estimated remaining time, and a
warning line whenever a value crosses its threshold (THRESHOLDS).

`HudModel` remembers what one telemetry snapshot cannot say (when the flight started, how fast the
battery drains); `hud_html` draws it as HTML with an inline SVG attitude indicator, so it costs the
browser a DOM update, not an image decode, and needs no WebGL.
"""
from __future__ import annotations

import dataclasses
import html
import math
from collections import deque
from dataclasses import dataclass

from fusion.types import GeoPoint, VehicleState

EARTH_RADIUS_M = 6_378_137.0

# value -> (warning, critical) thresholds; a pilot's usual limits, tune per airframe
THRESHOLDS = {
    "battery_pct": (30.0, 15.0),        # below
    "battery_min": (5.0, 2.0),          # estimated minutes left, below
    "satellites": (8, 5),               # below
    "rssi_pct": (40.0, 20.0),           # below
    "descent_m_s": (3.0, 5.0),          # sink rate, above
    "home_m": (500.0, 1000.0),          # distance from home, above
}
GOOD_FIX = ("FIX_3D", "FIX_DGPS", "RTK_FLOAT", "RTK_FIXED", "3D", "DGPS")


def distance_bearing(a: GeoPoint, b: GeoPoint) -> tuple[float, float]:
    """Great-circle distance (m) and initial bearing (deg from north) from a to b."""
    la1, la2 = math.radians(a.latitude_deg), math.radians(b.latitude_deg)
    dlo = math.radians(b.longitude_deg - a.longitude_deg)
    h = math.sin((la2 - la1) / 2) ** 2 + math.cos(la1) * math.cos(la2) * math.sin(dlo / 2) ** 2
    d = 2 * EARTH_RADIUS_M * math.asin(min(1.0, math.sqrt(h)))
    y = math.sin(dlo) * math.cos(la2)
    x = math.cos(la1) * math.sin(la2) - math.sin(la1) * math.cos(la2) * math.cos(dlo)
    return d, math.degrees(math.atan2(y, x)) % 360


@dataclass(frozen=True, slots=True)
class HudValues:
    roll_deg: float
    pitch_deg: float
    heading_deg: float
    vertical_speed_m_s: float  # up positive
    home_distance_m: float | None
    home_bearing_deg: float | None  # from the vehicle to home
    flight_time_s: float | None
    gps_fix: str
    satellites: int
    rssi_pct: float  # NaN when the vehicle sends no RADIO_STATUS
    battery_pct: float
    battery_remaining_s: float | None
    warnings: tuple[tuple[str, str], ...]  # (severity, text)


class HudModel:
    """Flight time (since the vehicle took off) and the battery's drain rate, from successive states."""

    def __init__(self, window_s: float = 120.0) -> None:
        self.window_s = window_s
        self._airborne_since: float | None = None
        self._last_flight_s: float | None = None
        self._battery: deque[tuple[float, float]] = deque()

    def update(self, v: VehicleState, now_s: float, rssi_pct: float = float("nan")) -> HudValues:
        if v.in_air or (v.armed and v.landed_state in ("in_air", "taking_off", "landing")):
            if self._airborne_since is None:
                self._airborne_since = now_s
            self._last_flight_s = now_s - self._airborne_since
        else:
            self._airborne_since = None  # the last flight's time stays shown until the next take-off
        bat = v.battery_remaining_pct
        if math.isfinite(bat):
            if self._battery and bat > self._battery[-1][1] + 5:
                self._battery.clear()  # a fresh battery
            self._battery.append((now_s, bat))
            while self._battery and now_s - self._battery[0][0] > self.window_s:
                self._battery.popleft()
        remaining = self._remaining_s()
        home_d = home_b = None
        if v.position is not None and v.home is not None:
            home_d, home_b = distance_bearing(v.position, v.home)
        vz = -float(v.velocity_ned_m_s[2])
        vals = HudValues(v.roll_deg, v.pitch_deg, v.heading_deg, vz, home_d, home_b, self._last_flight_s,
                         v.gps_fix, int(v.gps_satellites), rssi_pct, bat, remaining, ())
        return dataclasses.replace(vals, warnings=warnings(vals, v))

    def _remaining_s(self) -> float | None:
        """Least-squares drain rate over the window; None until it spans 20 s and drains."""
        pts = list(self._battery)
        if len(pts) < 3 or pts[-1][0] - pts[0][0] < 20.0:
            return None
        n = len(pts)
        mt = sum(t for t, _ in pts) / n
        mb = sum(b for _, b in pts) / n
        den = sum((t - mt) ** 2 for t, _ in pts)
        slope = sum((t - mt) * (b - mb) for t, b in pts) / den if den > 0 else 0.0  # % per second
        if slope >= -1e-4:
            return None
        return max(0.0, pts[-1][1] / -slope)


def warnings(h: HudValues, v: VehicleState) -> tuple[tuple[str, str], ...]:
    out: list[tuple[str, str]] = []

    def below(key: str, value: float, text: str) -> None:
        warn, crit = THRESHOLDS[key]
        if math.isfinite(value) and value < crit:
            out.append(("critical", text))
        elif math.isfinite(value) and value < warn:
            out.append(("warning", text))

    def above(key: str, value: float, text: str) -> None:
        warn, crit = THRESHOLDS[key]
        if math.isfinite(value) and value > crit:
            out.append(("critical", text))
        elif math.isfinite(value) and value > warn:
            out.append(("warning", text))

    if not v.connected:
        out.append(("critical", "LINK LOST"))
    below("battery_pct", h.battery_pct, f"BATTERY {h.battery_pct:.0f} %")
    if h.battery_remaining_s is not None:
        below("battery_min", h.battery_remaining_s / 60, f"BATTERY ~{h.battery_remaining_s / 60:.0f} min left")
    if v.connected and h.gps_fix.upper() not in GOOD_FIX:
        out.append(("critical", f"GPS {h.gps_fix.replace('_', ' ')}"))
    elif v.connected:
        below("satellites", h.satellites, f"GPS {h.satellites} satellites")
    below("rssi_pct", h.rssi_pct, f"RADIO RSSI {h.rssi_pct:.0f} %")
    above("descent_m_s", -h.vertical_speed_m_s, f"DESCENDING {-h.vertical_speed_m_s:.1f} m/s")
    if h.home_distance_m is not None:
        above("home_m", h.home_distance_m, f"{h.home_distance_m:.0f} m FROM HOME")
    return tuple(out)


def _fmt_s(s: float | None) -> str:
    if s is None or not math.isfinite(s):
        return "—"
    s = int(s)
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


def attitude_svg(roll_deg: float, pitch_deg: float, size: int = 96) -> str:
    """An artificial horizon: the sky/ground disc rolls and shifts with the attitude (10° a tick)."""
    r = size / 2
    roll = roll_deg if math.isfinite(roll_deg) else 0.0
    pitch = max(-60.0, min(60.0, pitch_deg if math.isfinite(pitch_deg) else 0.0))
    px_per_deg = r / 35
    dy = pitch * px_per_deg
    ticks = "".join(
        f"<line x1='{r - (10 if k % 20 else 16)}' x2='{r + (10 if k % 20 else 16)}' y1='{r - k * px_per_deg + dy:.1f}' "
        f"y2='{r - k * px_per_deg + dy:.1f}' stroke='white' stroke-width='1'/>"
        for k in range(-30, 31, 10) if k)
    return (
        f"<svg data-aerotag='attitude' data-roll='{roll:.1f}' data-pitch='{pitch:.1f}' width='{size}' height='{size}' "
        f"viewBox='0 0 {size} {size}' style='flex:none'>"
        f"<defs><clipPath id='hz'><circle cx='{r}' cy='{r}' r='{r - 1}'/></clipPath></defs>"
        f"<g clip-path='url(#hz)'><g transform='rotate({0.0 - roll:.1f} {r} {r})'>"
        f"<rect x='{-size}' y='{-2 * size}' width='{3 * size}' height='{2 * size + r + dy:.1f}' fill='#3a8ee6'/>"
        f"<rect x='{-size}' y='{r + dy:.1f}' width='{3 * size}' height='{2 * size}' fill='#9a6a3a'/>"
        f"<line x1='{-size}' x2='{2 * size}' y1='{r + dy:.1f}' y2='{r + dy:.1f}' stroke='white' stroke-width='1.5'/>"
        f"{ticks}</g></g>"
        f"<path d='M {r - 26} {r} h 16 l 10 8 l 10 -8 h 16' fill='none' stroke='#ffd000' stroke-width='3'/>"
        f"<circle cx='{r}' cy='{r}' r='{r - 1}' fill='none' stroke='#222' stroke-width='2'/></svg>")


def hud_html(h: HudValues) -> str:
    def cell(label: str, value: str, key: str) -> str:
        return (f"<div data-aerotag='hud-{key}' style='min-width:72px'><div style='color:#666;font-size:10px'>"
                f"{label}</div><div style='font-weight:600'>{value}</div></div>")

    vs = h.vertical_speed_m_s
    vs_text = f"{'▲' if vs > 0.2 else '▼' if vs < -0.2 else '■'} {abs(vs):.1f} m/s"
    home = "—" if h.home_distance_m is None else f"{h.home_distance_m:.0f} m @ {h.home_bearing_deg:.0f}°"
    rssi = "—" if not math.isfinite(h.rssi_pct) else f"{h.rssi_pct:.0f} %"
    bat = "—" if not math.isfinite(h.battery_pct) else f"{h.battery_pct:.0f} %"
    if h.battery_remaining_s is not None:
        bat += f" (~{_fmt_s(h.battery_remaining_s)})"
    cells = "".join([
        cell("Vertical speed", vs_text, "vs"), cell("Home", home, "home"),
        cell("Flight time", _fmt_s(h.flight_time_s), "time"),
        cell("GPS", f"{html.escape(h.gps_fix.replace('_', ' '))} · {h.satellites} sats", "gps"),
        cell("Radio RSSI", rssi, "rssi"), cell("Battery", bat, "battery"),
        cell("Attitude", f"R {h.roll_deg:.0f}° P {h.pitch_deg:.0f}° H {h.heading_deg:.0f}°", "att")])
    warn = "".join(f"<span data-aerotag='hud-warning' data-severity='{sev}' style='background:"
                   f"{'#c00000' if sev == 'critical' else '#e08a00'};color:white;padding:1px 6px;margin-right:4px;"
                   f"border-radius:3px;font-weight:700'>{html.escape(t)}</span>" for sev, t in h.warnings)
    return (f"<div data-aerotag='hud' style='font-size:12px'><div style='display:flex;gap:10px;align-items:center'>"
            f"{attitude_svg(h.roll_deg, h.pitch_deg)}<div style='display:flex;flex-wrap:wrap;gap:6px 10px'>{cells}"
            f"</div></div><div style='margin-top:3px;min-height:16px'>{warn}</div></div>")
