"""The 3D scene of one client: ground, drone and camera frustum, people with labels and trails, fall
markers, home, mission path, no-go zones.

World frame = local ENU metres from the mission origin (x east, y north, z up). `SceneView` keeps a
handle per scene node and assigns to it (viser's way); nodes for people who left are removed.
`TrailBook` is the shared, pure memory of where each person walked.
"""
from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from fusion.ground import rotation_from_angles
from ui.model import PersonRow

RGB = {
    "tagged": (60, 190, 60),
    "tentative": (255, 170, 0),
    "unknown": (230, 50, 50),
    "out_of_view": (150, 150, 150),
}
SELECTED_RGB = (0, 230, 255)


def _wxyz_from_matrix(R: np.ndarray) -> tuple[float, float, float, float]:
    import viser.transforms as vtf

    return tuple(float(v) for v in vtf.SO3.from_matrix(R).wxyz)


class TrailBook:
    """The last `max_points` ground positions of each person, keyed by watch (when tagged) or track.

    Keying by watch keeps one trail per wearer across tracker ID switches.
    """

    def __init__(self, max_points: int = 200, min_step_m: float = 0.3) -> None:
        self.max_points = max_points
        self.min_step_m = min_step_m
        self._trails: dict[str, deque[tuple[float, float]]] = {}

    @staticmethod
    def key_of(row: PersonRow) -> str:
        return f"watch:{row.watch_id}" if row.watch_id and row.state == "tagged" else row.key

    def add(self, rows: Sequence[PersonRow]) -> None:
        for row in rows:
            if row.ground_en_m is None or not all(np.isfinite(row.ground_en_m)):
                continue
            trail = self._trails.setdefault(self.key_of(row), deque(maxlen=self.max_points))
            p = (float(row.ground_en_m[0]), float(row.ground_en_m[1]))
            if not trail or np.hypot(p[0] - trail[-1][0], p[1] - trail[-1][1]) >= self.min_step_m:
                trail.append(p)

    def get(self, key: str) -> list[tuple[float, float]]:
        return list(self._trails.get(key, ()))

    def keys(self) -> list[str]:
        return list(self._trails)


@dataclass
class SceneInput:
    """Everything the 3D scene draws, in ENU metres."""

    drone_enu_m: tuple[float, float, float] | None = None
    camera_ypr_deg: tuple[float, float, float] = (0.0, -90.0, 0.0)
    hfov_deg: float = 70.0
    aspect: float = 16 / 9
    people: Sequence[PersonRow] = ()
    trails: dict[str, list[tuple[float, float]]] = field(default_factory=dict)
    falls: Sequence[tuple[int, float, float, str, bool]] = ()  # (alert id, east, north, label, open)
    home_en_m: tuple[float, float] | None = None
    mission_enu_m: Sequence[tuple[float, float, float]] = ()
    no_go_zones_en_m: Sequence[Sequence[tuple[float, float]]] = ()
    selected: str | None = None


def _same(a, b) -> bool:
    if isinstance(a, (tuple, list, np.ndarray)) or isinstance(b, (tuple, list, np.ndarray)):
        a, b = np.asarray(a, float), np.asarray(b, float)
        return a.shape == b.shape and bool(np.allclose(a, b, atol=1e-3))
    return a == b


class SceneView:
    """Every assignment goes through `_set`, which sends nothing when the value did not change:
    the browser renders on demand, and with software WebGL each render costs a lot."""

    def __init__(self, scene, *, on_select: Callable[[str], None] | None = None,
                 field_size_m: float = 200.0) -> None:
        self.scene = scene
        self._values: dict[tuple[int, str], object] = {}
        self.on_select = on_select
        self._people: dict[str, tuple] = {}
        self._trails: dict[str, tuple] = {}
        self._falls: dict[int, tuple] = {}
        self._static_key: tuple | None = None
        self._static: list = []
        scene.add_grid("/ground", width=field_size_m, height=field_size_m, plane="xy", cell_size=5.0,
                       section_size=25.0, plane_color=(225, 232, 220), plane_opacity=1.0,
                       position=(0.0, 0.0, -0.01))
        self._drone = scene.add_box("/drone", color=(40, 40, 40), dimensions=(0.8, 0.8, 0.2), visible=False)
        self._drone_label = scene.add_label("/drone/label", "drone", position=(0.0, 0.0, 0.6),
                                            anchor="bottom-center")
        self._frustum = scene.add_camera_frustum("/camera", fov=np.radians(40.0), aspect=16 / 9, scale=4.0,
                                                 color=(30, 90, 220), thickness=0.05, visible=False)
        self._home = scene.add_cylinder("/home", radius=1.0, height=0.05, color=(30, 160, 60), visible=False)
        self._home_label = scene.add_label("/home/label", "H home", position=(0, 0, 0.3), anchor="bottom-center")

    def _set(self, handle, attr: str, value) -> None:
        k = (id(handle), attr)
        if k in self._values and _same(self._values[k], value):
            return
        self._values[k] = value
        setattr(handle, attr, value)

    def _forget(self, handle) -> None:
        for k in [k for k in self._values if k[0] == id(handle)]:
            del self._values[k]
        handle.remove()

    # -------------------------------------------------------------- update

    def update(self, s: SceneInput) -> None:
        self._update_drone(s)
        self._update_people(s)
        self._update_trails(s)
        self._update_falls(s)
        self._update_static(s)

    def _update_drone(self, s: SceneInput) -> None:
        if s.drone_enu_m is None:
            self._set(self._drone, "visible", False)
            self._set(self._frustum, "visible", False)
            return
        e, n, u = s.drone_enu_m
        yaw, pitch, roll = s.camera_ypr_deg
        self._set(self._drone, "position", (e, n, u))
        self._set(self._drone, "wxyz", _wxyz_from_matrix(rotation_from_angles(yaw, 0.0, 0.0)))
        self._set(self._drone, "visible", True)
        vfov = 2 * np.arctan(np.tan(np.radians(s.hfov_deg) / 2) / max(s.aspect, 1e-3))
        self._set(self._frustum, "fov", float(vfov))
        self._set(self._frustum, "aspect", float(s.aspect))
        self._set(self._frustum, "position", (e, n, u))
        self._set(self._frustum, "wxyz", _wxyz_from_matrix(rotation_from_angles(yaw, pitch, roll)))
        self._set(self._frustum, "visible", True)

    def _person_nodes(self, key: str):
        safe = key.replace("/", "_").replace(":", "_")
        body = self.scene.add_cylinder(f"/people/{safe}", radius=0.5, height=1.7, color=RGB["unknown"],
                                       position=(0.0, 0.0, 0.85))
        label = self.scene.add_label(f"/people/{safe}/label", key, position=(0.0, 0.0, 1.2),
                                     anchor="bottom-center")
        if self.on_select is not None:
            cb = self.on_select

            @body.on_click
            def _(_event, key=key) -> None:
                cb(key)
        return body, label

    def _update_people(self, s: SceneInput) -> None:
        live = {r.key: r for r in s.people if r.ground_en_m is not None and all(np.isfinite(r.ground_en_m))}
        for key in list(self._people):
            if key not in live:
                body, label = self._people.pop(key)
                self._values.pop((id(label), "text"), None)
                self._forget(body)  # its label goes with it
        for key, row in live.items():
            if key not in self._people:
                self._people[key] = self._person_nodes(key)
            body, label = self._people[key]
            e, n = row.ground_en_m  # type: ignore[misc]
            selected = key == s.selected
            self._set(body, "position", (float(e), float(n), 0.85))
            # the selected person turns cyan (one node per person: every node costs the browser a render)
            self._set(body, "color", SELECTED_RGB if selected else RGB.get(row.state, RGB["unknown"]))
            text = ("▶ " if selected else "") + row.label + ("  FALL" if row.posture == "fall" else "")
            self._set(label, "text", text)

    def _update_trails(self, s: SceneInput) -> None:
        for key in list(self._trails):
            if key not in s.trails or len(s.trails[key]) < 2:
                self._trails.pop(key)[0].remove()
        for key, pts in s.trails.items():
            if len(pts) < 2:
                continue
            last = (len(pts), pts[-1])
            if key in self._trails and self._trails[key][1] == last:
                continue
            p = np.asarray(pts, np.float32)
            seg = np.stack([p[:-1], p[1:]], axis=1)
            seg = np.concatenate([seg, np.full((*seg.shape[:2], 1), 0.05, np.float32)], axis=2)
            if key in self._trails:
                self._trails[key][0].points = seg
            else:
                safe = key.replace("/", "_").replace(":", "_")
                h = self.scene.add_line_segments(f"/trails/{safe}", seg, colors=(90, 90, 200), thickness=0.08)
                self._trails[key] = (h, last)
                continue
            self._trails[key] = (self._trails[key][0], last)

    def _update_falls(self, s: SceneInput) -> None:
        wanted = {a[0]: a for a in s.falls}
        for aid in list(self._falls):
            if aid not in wanted:
                marker, label, _ = self._falls.pop(aid)
                self._values.pop((id(label), "text"), None)
                self._forget(marker)  # its label goes with it
        for aid, (_, e, n, text, is_open) in wanted.items():
            colour = (220, 0, 0) if is_open else (150, 120, 120)
            if aid not in self._falls:
                marker = self.scene.add_icosphere(f"/falls/{aid}", radius=0.6, color=colour, position=(e, n, 0.3))
                label = self.scene.add_label(f"/falls/{aid}/label", f"FALL {text}", position=(0, 0, 0.8),
                                             anchor="bottom-center")
                self._falls[aid] = (marker, label, is_open)
            elif self._falls[aid][2] != is_open:
                self._falls[aid][0].color = colour
                self._falls[aid] = (self._falls[aid][0], self._falls[aid][1], is_open)

    def _update_static(self, s: SceneInput) -> None:
        key = (s.home_en_m, tuple(s.mission_enu_m), tuple(tuple(z) for z in s.no_go_zones_en_m))
        if key == self._static_key:
            return
        self._static_key = key
        for h in self._static:
            h.remove()
        self._static = []
        if s.home_en_m is not None:
            self._set(self._home, "position", (s.home_en_m[0], s.home_en_m[1], 0.02))
            self._set(self._home, "visible", True)
        if len(s.mission_enu_m) >= 2:
            p = np.asarray(s.mission_enu_m, np.float32)
            seg = np.stack([p[:-1], p[1:]], axis=1)
            self._static.append(self.scene.add_line_segments("/mission/path", seg, colors=(240, 140, 0),
                                                             thickness=0.15))
            for i, (e, n, u) in enumerate(s.mission_enu_m):
                self._static.append(self.scene.add_label(f"/mission/wp{i}", f"{i + 1}", position=(e, n, u),
                                                         anchor="bottom-center"))
        for i, zone in enumerate(s.no_go_zones_en_m):
            if len(zone) < 3:
                continue
            p = np.asarray([(x, y, 0.1) for x, y in zone], np.float32)
            seg = np.stack([p, np.roll(p, -1, axis=0)], axis=1)
            self._static.append(self.scene.add_line_segments(f"/nogo/{i}", seg, colors=(220, 0, 0),
                                                             thickness=0.25))
            c = p.mean(axis=0)
            self._static.append(self.scene.add_label(f"/nogo_labels/{i}", "NO-GO", position=tuple(c),
                                                     anchor="center-center"))
