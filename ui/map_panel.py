"""One page's map: the Map tab (2D map, pan, zoom, follow the drone), the textured ground in its 3D
view, and, on a pilot page, click-to-act: with *Click on the map to act* on, a click on the ground in
the 3D view asks *Go here* (at an altitude the pilot gives), *Point camera here* (ROI) or *Add
waypoint*; the dialog is the confirmation, and what it sends goes through `WebView.submit`, so only the
page in control gets it through.

Intents (docs/webview.md): goto {latitude_deg, longitude_deg, relative_altitude_m, east_m, north_m},
roi {latitude_deg, longitude_deg, altitude_m (above home, 0 = ground), east_m, north_m},
add_waypoint {latitude_deg, longitude_deg, altitude_m, east_m, north_m}.
"""
from __future__ import annotations

import html
import logging
import math
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from fusion.types import Intent
from ui.map import MapLayer, MapRenderer, camera_footprint
from fusion.geodesy import enu_to_geo

log = logging.getLogger("ui.map")

PERIOD_S = 1.0  # the 2D map's refresh (a JPEG per page, only when something on it moved)
GROUND_PX = 512  # the 3D ground's texture: software WebGL uploads it on the page's main thread
ZOOMS_M = (25.0, 50.0, 100.0, 200.0, 400.0)
# One thread draws every page's map: building the base from the rasters (seconds, once), the 2D map
# and the ground texture (tens of ms each) must never hold up a page's video frame.
_WORKER = ThreadPoolExecutor(max_workers=1, thread_name_prefix="aerotag-map")


def ground_hit(ray_origin, ray_direction) -> tuple[float, float] | None:
    """Where a view ray meets the ground (up = 0), or None when it points at the sky."""
    if ray_origin is None or ray_direction is None:
        return None
    o, d = np.asarray(ray_origin, float), np.asarray(ray_direction, float)
    if not (np.all(np.isfinite(o)) and np.all(np.isfinite(d))) or d[2] >= -1e-9:
        return None
    k = -o[2] / d[2]
    if k < 0:
        return None
    return float(o[0] + k * d[0]), float(o[1] + k * d[1])


def _rounded(v, digits: int = 1) -> tuple | None:
    """A position as a hashable key (tuples, lists or numpy arrays; None stays None)."""
    if v is None:
        return None
    return tuple(round(float(x), digits) if math.isfinite(float(x)) else None for x in v)


class MapPanel:
    def __init__(self, page, gui, layer: MapLayer, *, pilot: bool,
                 submit: Callable[[Intent], bool] | None = None) -> None:
        self.page, self.gui, self.layer = page, gui, layer
        self.submit = submit
        self.renderer = MapRenderer((640, 480))
        self.span_m = 100.0
        self.center = (0.0, 0.0)
        self._ground_for = None
        self._last = -1e9
        self._modal = None
        self._key = None
        self._pending = threading.Event()  # a drawing of this page's map is queued or under way
        self.image = gui.add_image(np.zeros((48, 64, 3), np.uint8), label=None, format="jpeg", jpeg_quality=80)
        self.zoom = gui.add_button_group("Zoom", options=("-", "+"))
        self.zoom.on_click(lambda e: self._zoom(e.target.value if hasattr(e.target, "value") else "+"))
        self.pan = gui.add_button_group("Pan", options=("W", "N", "S", "E"))
        self.pan.on_click(lambda e: self._pan(e.target.value))
        self.follow = gui.add_checkbox("Centre on the drone", initial_value=True)
        self.act = None
        if pilot:
            self.act = gui.add_checkbox("Click on the map to act", initial_value=False,
                                        hint="then click the ground in the 3D view: go here, point the camera, add a waypoint")
            self.act.on_update(lambda _e: self._act_toggled())
        self.info = gui.add_html("")
        self._info = None

    # ---------------------------------------------------------------- 2D map
    def _zoom(self, which: str) -> None:
        i = min(range(len(ZOOMS_M)), key=lambda k: abs(ZOOMS_M[k] - self.span_m))
        i = max(0, min(len(ZOOMS_M) - 1, i + (1 if which == "-" else -1)))
        self.span_m = ZOOMS_M[i]
        self._last = -1e9

    def _pan(self, which: str) -> None:
        self.follow.value = False
        step = self.span_m / 4
        de, dn = {"W": (-step, 0), "E": (step, 0), "N": (0, step), "S": (0, -step)}.get(which, (0, 0))
        self.center = (self.center[0] + de, self.center[1] + dn)
        self._last = -1e9

    def render(self, vs, *, force: bool = False) -> None:
        """Queue a drawing on the map worker (at most one per page at a time, one a second)."""
        now = time.monotonic()
        if (not force and now - self._last < PERIOD_S) or self._pending.is_set():
            return
        self._last = now
        self._pending.set()
        _WORKER.submit(self._draw_logged, vs, force)

    def _draw_logged(self, vs, force: bool) -> None:
        try:
            self.draw(vs, force=force)
        except Exception:
            log.exception("drawing the map failed")
        finally:
            self._pending.clear()

    def draw(self, vs, *, force: bool = False) -> None:
        base = self.layer.base(vs.origin)
        s = vs.scene
        self.layer.note_drone(s.drone_enu_m)
        if self.follow.value and s.drone_enu_m is not None and all(math.isfinite(v) for v in s.drone_enu_m[:2]):
            self.center = (float(s.drone_enu_m[0]), float(s.drone_enu_m[1]))
        # nothing moved: send nothing (every image is a decode on the browser's main thread, the video's)
        key = (id(base), self.center, self.span_m, _rounded(s.drone_enu_m), _rounded([vs.vehicle.heading_deg], 0),
               s.selected, tuple((r.key, r.state, _rounded(r.ground_en_m)) for r in s.people),
               len(self.layer.drone_trail), len(s.mission_enu_m), len(s.no_go_zones_en_m), _rounded(s.home_en_m))
        if key == self._key and not force:
            return
        self._key = key
        img = self.renderer.render(base, s, center_en=self.center, span_m=self.span_m,
                                   heading_deg=vs.vehicle.heading_deg, drone_trail=self.layer.trail(),
                                   footprint=camera_footprint(s))
        self.image.image = img
        info = ("<div data-aerotag='map-info' style='font-size:12px'>"
                + (f"<b style='color:#c00'>Map not drawn:</b> {html.escape(base.error)}" if base.error else
                   ("map: " + html.escape(", ".join(n.rsplit('/', 1)[-1] for n in base.names)) if base.names
                    else "no map configured (map.sources): a 10 m grid"))
                + f" · {self.span_m:g} m across</div>")
        if info != self._info:
            self._info = info
            self.info.content = info
        if base is not self._ground_for and vs.origin is not None:
            self._ground_for = base
            import cv2

            tex = cv2.resize(base.image, (GROUND_PX, GROUND_PX), interpolation=cv2.INTER_AREA) \
                if base.image.shape[0] > GROUND_PX else base.image
            self.page.client.scene.add_image("/map/ground", tex, 2 * base.half_m, 2 * base.half_m,
                                             format="jpeg", jpeg_quality=80, position=(0.0, 0.0, -0.03),
                                             cast_shadow=False, receive_shadow=False)

    # ---------------------------------------------------------------- click to act
    def _act_toggled(self) -> None:
        scene = self.page.client.scene
        if self.act is not None and self.act.value:
            scene.on_pointer_event("click")(self._clicked)
        else:
            scene.remove_pointer_callback()

    def _clicked(self, event) -> None:
        hit = ground_hit(event.ray_origin, event.ray_direction)
        if hit is None:
            self.page.popup("Map", "that click is not on the ground", "warning", 4.0)
            return
        self.ask(*hit)

    def target(self, east_m: float, north_m: float) -> dict:
        args: dict = {"east_m": round(east_m, 2), "north_m": round(north_m, 2)}
        origin = self.page.view.state.origin
        if origin is not None:
            g = enu_to_geo(origin, east_m, north_m)
            args.update(latitude_deg=g.latitude_deg, longitude_deg=g.longitude_deg)
        return args

    def ask(self, east_m: float, north_m: float) -> None:
        """The confirmation dialog for a point on the ground (also what a test's click lands in)."""
        gui = self.gui
        if self._modal is not None and not self._modal.closed:
            self._modal.close()
        args = self.target(east_m, north_m)
        if "latitude_deg" not in args:
            self.page.popup("Map", "no mission origin yet: the point cannot be placed on the earth", "warning", 6.0)
            return
        alt_now = float(self.page.view.state.vehicle.relative_altitude_m or 0.0)
        modal = gui.add_modal("On the map")
        self._modal = modal
        with modal:
            gui.add_markdown(f"E {east_m:.1f} m, N {north_m:.1f} m · {args['latitude_deg']:.6f}, "
                             f"{args['longitude_deg']:.6f}")
            alt = gui.add_number("Altitude above home (m)", initial_value=round(max(alt_now, 10.0), 1),
                                 min=2.0, max=120.0, step=0.5)
            go = gui.add_button("Go here", color="blue")
            roi = gui.add_button("Point camera here")
            wp = gui.add_button("Add waypoint")
            cancel = gui.add_button("Cancel")

        def send(name: str, extra: dict) -> None:
            if not modal.closed:
                modal.close()
            if self.submit is not None:
                self.submit(Intent(name, {**args, **extra}, origin=f"pilot@{self.page.address}"))

        go.on_click(lambda _e: send("goto", {"relative_altitude_m": float(alt.value)}))
        roi.on_click(lambda _e: send("roi", {"altitude_m": 0.0}))
        wp.on_click(lambda _e: send("add_waypoint", {"altitude_m": float(alt.value)}))
        cancel.on_click(lambda _e: modal.close())
