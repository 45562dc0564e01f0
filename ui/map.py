"""The map: a 2D map panel (north up) and the textured ground of the 3D scene, from the user's offline
rasters (drivers.maptiles: MBTiles, XYZ tile folder, orthophoto), with what a pilot looks for on it:
vehicle and heading, its trail, home, mission, geofence and no-go zones, tagged people and unknowns,
the camera's footprint on the ground.

The 2D panel is drawn server-side with OpenCV (one affine warp of the base, then vector overlays) and
sent as a JPEG, so it costs the browser nothing (the video needs its main thread); each page pans and
zooms its own. Clicks on the map are in the 3D view (viser reports clicks there, not on images):
with *Click on the map to act* on, a click on the ground asks what to do there (ui.map_actions).
"""
from __future__ import annotations

import logging
import math
import threading
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fusion.types import GeoPoint
from fusion.ground import rotation_from_angles
from ui.scene import RGB, SELECTED_RGB, SceneInput

log = logging.getLogger("ui.map")

FENCE_RGB = (230, 40, 40)
MISSION_RGB = (255, 220, 0)
DRONE_RGB = (30, 140, 255)
TRAIL_RGB = (0, 200, 255)
FOOTPRINT_RGB = (255, 255, 255)


@dataclass(frozen=True)
class MapBase:
    """The ground raster around the origin: `image` (RGB, row 0 north) spans [-half_m, half_m]² E/N."""

    image: np.ndarray
    half_m: float
    origin: GeoPoint | None
    names: tuple[str, ...] = ()
    error: str | None = None  # what went wrong with the user's sources (shown on the panel)


def plain_base(half_m: float, size_px: int = 512, error: str | None = None, origin: GeoPoint | None = None) -> MapBase:
    """No map (or a bad one): a neutral ground with a 10 m grid, so the overlays still make sense."""
    import cv2

    img = np.full((size_px, size_px, 3), (58, 72, 60), np.uint8)
    step = 10.0 * size_px / (2 * half_m)
    for k in range(int(size_px / step) + 1):
        p = int(round(size_px / 2 + (k - int(size_px / step / 2)) * step))
        cv2.line(img, (p, 0), (p, size_px), (80, 96, 82), 1)
        cv2.line(img, (0, p), (size_px, p), (80, 96, 82), 1)
    return MapBase(img, half_m, origin, (), error)


def load_base(sources: Sequence[str], origin: GeoPoint, *, half_m: float = 150.0, size_px: int = 1024) -> MapBase:
    """The user's rasters composed around `origin`; a bad source gives the plain base and its error."""
    from drivers.maptiles import MapError, compose, open_source

    if not sources:
        return plain_base(half_m, origin=origin)
    try:
        opened = [open_source(s) for s in sources]
        img = compose(opened, origin.latitude_deg, origin.longitude_deg, half_m, size_px)
    except MapError as e:
        log.error("map not drawn: %s", e)
        return plain_base(half_m, error=str(e), origin=origin)
    # where the user's rasters have no pixels, the plain ground: the overlays stay readable there
    empty = ~img.any(axis=2)
    if empty.any():
        img[empty] = plain_base(half_m, size_px).image[empty]
    return MapBase(img, half_m, origin, tuple(str(s) for s in sources))


class MapLayer:
    """The base shared by every page of a view, built once per origin (thread-safe)."""

    def __init__(self, sources: Sequence[str] = (), *, half_m: float = 150.0, size_px: int = 1024) -> None:
        self.sources = list(sources)
        self.half_m, self.size_px = float(half_m), int(size_px)
        self._lock = threading.Lock()
        self._base: MapBase | None = None
        self.drone_trail: deque[tuple[float, float]] = deque(maxlen=7200)  # 1 h at one point per 0.5 s

    def base(self, origin: GeoPoint | None) -> MapBase:
        with self._lock:
            b = self._base
            if b is not None and (origin is None or b.origin == origin):
                return b
            if origin is None:
                self._base = plain_base(self.half_m)
            else:
                self._base = load_base(self.sources, origin, half_m=self.half_m, size_px=self.size_px)
            return self._base

    def note_drone(self, drone_enu_m) -> None:
        if drone_enu_m is None or not all(math.isfinite(v) for v in drone_enu_m[:2]):
            return
        p = (float(drone_enu_m[0]), float(drone_enu_m[1]))
        with self._lock:
            t = self.drone_trail
            if not t or math.hypot(p[0] - t[-1][0], p[1] - t[-1][1]) >= 0.5:
                t.append(p)

    def trail(self) -> list[tuple[float, float]]:
        with self._lock:
            return list(self.drone_trail)


def camera_footprint(s: SceneInput) -> list[tuple[float, float]] | None:
    """Where the image's corners meet the ground (E/N metres); rays above the horizon are cut at 200 m."""
    if s.drone_enu_m is None:
        return None
    e0, n0, u0 = s.drone_enu_m
    if not (u0 > 0 and all(math.isfinite(v) for v in (e0, n0, u0))):
        return None
    R = rotation_from_angles(*s.camera_ypr_deg)
    tx = math.tan(math.radians(s.hfov_deg) / 2)
    ty = tx / max(s.aspect, 1e-3)
    out = []
    for cx, cy in ((-tx, -ty), (tx, -ty), (tx, ty), (-tx, ty)):
        d = R @ np.array([cx, cy, 1.0])
        if d[2] < -1e-6:
            k = min(u0 / -d[2], 200.0 / max(np.linalg.norm(d[:2]), 1e-6))
        else:
            k = 200.0 / max(np.linalg.norm(d[:2]), 1e-6)
        out.append((e0 + k * d[0], n0 + k * d[1]))
    return out


class MapRenderer:
    """Draws the 2D map of a window (centre, span in metres) into an image of `size_px`."""

    def __init__(self, size_px: tuple[int, int] = (640, 480)) -> None:
        self.size_px = size_px

    def render(self, base: MapBase, s: SceneInput, *, center_en: tuple[float, float], span_m: float,
               heading_deg: float | None = None, drone_trail: Sequence[tuple[float, float]] = (),
               footprint: Sequence[tuple[float, float]] | None = None) -> np.ndarray:
        import cv2

        w, h = self.size_px
        ppm = w / span_m  # pixels per metre
        ce, cn = center_en
        bpx = base.image.shape[1] / (2 * base.half_m)
        # output pixel (x, y) -> base pixel: one affine warp, so panning costs the same at any zoom
        sx = bpx / ppm
        A = np.array([[sx, 0, (ce - w / 2 / ppm + base.half_m) * bpx],
                      [0, sx, (base.half_m - cn - h / 2 / ppm) * bpx]], np.float32)
        img = cv2.warpAffine(base.image, A, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                             borderMode=cv2.BORDER_CONSTANT, borderValue=(40, 40, 40))

        def px(pts) -> np.ndarray:
            a = np.asarray(pts, np.float64).reshape(-1, 2)
            return np.stack([(a[:, 0] - ce) * ppm + w / 2, (cn - a[:, 1]) * ppm + h / 2], 1).round().astype(np.int32)

        for zone in s.no_go_zones_en_m:
            if len(zone) >= 3:
                cv2.polylines(img, [px(zone)], True, FENCE_RGB, 2, cv2.LINE_AA)
        if len(s.mission_enu_m):
            m = px([(p[0], p[1]) for p in s.mission_enu_m])
            cv2.polylines(img, [m], False, MISSION_RGB, 2, cv2.LINE_AA)
            for i, p in enumerate(m, 1):
                cv2.circle(img, tuple(int(v) for v in p), 6, MISSION_RGB, -1, cv2.LINE_AA)
                cv2.putText(img, str(i), (int(p[0]) + 7, int(p[1]) - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                            MISSION_RGB, 1, cv2.LINE_AA)
        # trails: thin, not anti-aliased, points under a pixel apart merged (an hour is 7200 points)
        if len(drone_trail) >= 2:
            cv2.polylines(img, [_thin(px(drone_trail))], False, TRAIL_RGB, 1, cv2.LINE_8)
        people_trails = [_thin(px(t)) for t in s.trails.values() if len(t) >= 2]
        if people_trails:
            cv2.polylines(img, people_trails, False, (200, 200, 200), 1, cv2.LINE_8)
        if footprint:
            cv2.polylines(img, [px(footprint)], True, FOOTPRINT_RGB, 1, cv2.LINE_AA)
        if s.home_en_m is not None:
            x, y = px([s.home_en_m])[0]
            cv2.circle(img, (int(x), int(y)), 9, (255, 255, 255), 2, cv2.LINE_AA)
            cv2.putText(img, "H", (int(x) - 5, int(y) + 5), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1,
                        cv2.LINE_AA)
        pts = [(r, g) for r in s.people if (g := r.ground_en_m) is not None and all(np.isfinite(g))]
        if pts:
            xy = px([g for _r, g in pts])
            inside = (xy[:, 0] >= -20) & (xy[:, 0] <= w + 20) & (xy[:, 1] >= -20) & (xy[:, 1] <= h + 20)
            # a crowd's labels would cover the map: then only the selected person's and the unknowns'
            crowd = int(inside.sum()) > 40
            for (r, _g), (x, y), ok in zip(pts, xy.tolist(), inside):
                if not ok:
                    continue
                colour = RGB.get(r.state, RGB["out_of_view"])
                cv2.circle(img, (x, y), 5, colour, -1, cv2.LINE_8)
                if s.selected == r.key:
                    cv2.circle(img, (x, y), 9, SELECTED_RGB, 2, cv2.LINE_AA)
                if crowd and s.selected != r.key and r.state != "unknown":
                    continue
                label = "UNKNOWN" if r.state == "unknown" else (r.watch_id or r.key)
                cv2.putText(img, label, (x + 7, y + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, 1, cv2.LINE_8)
        if s.drone_enu_m is not None and all(math.isfinite(v) for v in s.drone_enu_m):
            x, y = px([s.drone_enu_m[:2]])[0]
            hd = math.radians(heading_deg if heading_deg is not None and math.isfinite(heading_deg)
                              else s.camera_ypr_deg[0])
            fwd = np.array([math.sin(hd), -math.cos(hd)])  # image y points south
            side = np.array([-fwd[1], fwd[0]])
            tri = np.array([[x, y] + 14 * fwd, [x, y] - 8 * fwd + 8 * side, [x, y] - 8 * fwd - 8 * side]).round()
            cv2.fillPoly(img, [tri.astype(np.int32)], DRONE_RGB, cv2.LINE_AA)
            cv2.polylines(img, [tri.astype(np.int32)], True, (255, 255, 255), 1, cv2.LINE_AA)
        # scale bar and north arrow
        bar_m = _nice(span_m / 5)
        cv2.line(img, (12, h - 14), (12 + int(bar_m * ppm), h - 14), (255, 255, 255), 3)
        cv2.putText(img, f"{bar_m:g} m", (14, h - 22), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
        cv2.arrowedLine(img, (w - 20, 44), (w - 20, 14), (255, 255, 255), 2, tipLength=0.4)
        cv2.putText(img, "N", (w - 26, 60), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
        if base.error:
            cv2.putText(img, "NO MAP: see the message below", (12, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.55,
                        (255, 80, 80), 1, cv2.LINE_AA)
        return img


def _thin(p: np.ndarray) -> np.ndarray:
    """Drop points that stay within the same pixel as the previous one kept (vectorised: adjacent only)."""
    if len(p) < 3:
        return p
    keep = np.ones(len(p), bool)
    keep[1:] = np.any(p[1:] != p[:-1], axis=1)
    return np.ascontiguousarray(p[keep])


def _nice(x: float) -> float:
    p = 10 ** math.floor(math.log10(max(x, 1e-6)))
    return next(m * p for m in (1, 2, 5, 10) if m * p >= x * 0.7)
