"""The drone camera's view of the simulated world, rendered with numpy and OpenCV.

Geometry (the convention of fusion.types.CameraPose): the camera sits at (east, north, up) in the
local ENU frame; yaw is clockwise from north, pitch negative looking down, roll right-positive.
Image axes are OpenCV's: x right, y down, z forward. `camera_rotation(pose)` gives the world->camera
rotation whose rows are the camera's right, down and forward directions in ENU.

The picture: a textured field (grass with mowing stripes, boundary lines, a 5 m grid of faint
marks) warped by the ground homography, sky above the horizon, people as shaded capsules (shirt,
trousers, skin, hair; each limb lit from the sun's side), and their shadows cast by the same sun.
People are drawn far to near, which also fills an id buffer: a keypoint is visible when its pixel
shows its own person. What a frame costs: `gcs bench sim-render` (docs/simulation.md).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np

from fusion.ground import camera_rotation as world_from_camera
from fusion.types import COCO17, CameraIntrinsics, CameraPose

J = {n: i for i, n in enumerate(COCO17)}
SKIN_BGR = ((150, 180, 225), (110, 140, 190), (70, 100, 150), (60, 80, 120), (170, 200, 235))
HAIR_BGR = ((30, 30, 40), (40, 70, 110), (20, 20, 20), (90, 120, 160), (150, 150, 150))
SKY_BGR = (235, 206, 170)
MIN_EYE_HEIGHT_M = 0.01  # the ground is drawn as seen from at least this height (see Renderer._ground)
OFF_FIELD_BGR = (50, 95, 70)

# limbs: (joint a, joint b, radius m, part) drawn as capsules; part picks the colour
LIMBS = (
    ("left_hip", "left_knee", 0.085, "trousers"), ("left_knee", "left_ankle", 0.062, "trousers"),
    ("right_hip", "right_knee", 0.085, "trousers"), ("right_knee", "right_ankle", 0.062, "trousers"),
    ("left_shoulder", "left_elbow", 0.055, "shirt"), ("left_elbow", "left_wrist", 0.044, "skin"),
    ("right_shoulder", "right_elbow", 0.055, "shirt"), ("right_elbow", "right_wrist", 0.044, "skin"),
)
HEAD_R_M = 0.105
# body parts in the id buffer (person index * 16 + part): a keypoint is visible when a pixel by it
# shows one of its own parts, so it can be hidden by other people and by its own body (the far arm
# behind the torso; the face of someone turned away)
PART = {"torso": 1, "head": 2, "neck": 3, "left_thigh": 4, "left_shank": 5, "right_thigh": 6, "right_shank": 7,
        "left_upper_arm": 8, "left_forearm": 9, "right_upper_arm": 10, "right_forearm": 11, "left_shoe": 12,
        "right_shoe": 13}
_LIMB_PART = {("left_hip", "left_knee"): "left_thigh", ("left_knee", "left_ankle"): "left_shank",
              ("right_hip", "right_knee"): "right_thigh", ("right_knee", "right_ankle"): "right_shank",
              ("left_shoulder", "left_elbow"): "left_upper_arm", ("left_elbow", "left_wrist"): "left_forearm",
              ("right_shoulder", "right_elbow"): "right_upper_arm", ("right_elbow", "right_wrist"): "right_forearm"}
KEYPOINT_PARTS: dict[str, tuple[str, ...]] = {
    "nose": ("head",), "left_eye": ("head",), "right_eye": ("head",), "left_ear": ("head",), "right_ear": ("head",),
    **{f"{s}_shoulder": ("torso", "neck", f"{s}_upper_arm") for s in ("left", "right")},
    **{f"{s}_elbow": (f"{s}_upper_arm", f"{s}_forearm") for s in ("left", "right")},
    **{f"{s}_wrist": (f"{s}_forearm",) for s in ("left", "right")},
    **{f"{s}_hip": ("torso", f"{s}_thigh") for s in ("left", "right")},
    **{f"{s}_knee": (f"{s}_thigh", f"{s}_shank") for s in ("left", "right")},
    **{f"{s}_ankle": (f"{s}_shank", f"{s}_shoe") for s in ("left", "right")},
}
FACE = ("nose", "left_eye", "right_eye")
_OWN = {k: frozenset(PART[p] for p in v) for k, v in KEYPOINT_PARTS.items()}


def camera_rotation(pose: CameraPose) -> np.ndarray:
    """World (ENU) -> camera (x right, y down, z forward) rotation, rows = right, down, forward: the
    transpose of fusion.ground.camera_rotation."""
    return world_from_camera(pose).T


def _intrinsics(pose: CameraPose, intrinsics: CameraIntrinsics | None) -> CameraIntrinsics:
    k = intrinsics or pose.intrinsics
    if k is None:
        raise ValueError("the camera pose carries no intrinsics; pass them")
    return k


def project(pose: CameraPose, points_enu: np.ndarray, intrinsics: CameraIntrinsics | None = None
            ) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (..., 2) and depths (..., ) of ENU points; depth <= 0 means behind the camera."""
    k = _intrinsics(pose, intrinsics)
    R = camera_rotation(pose)
    c = np.array([pose.east_m, pose.north_m, pose.up_m])
    pc = (np.asarray(points_enu, float) - c) @ R.T
    z = pc[..., 2]
    zs = np.where(np.abs(z) < 1e-6, 1e-6, z)
    uv = np.stack([k.fx_px * pc[..., 0] / zs + k.cx_px, k.fy_px * pc[..., 1] / zs + k.cy_px], -1)
    return uv, z


def ground_homography(pose: CameraPose, intrinsics: CameraIntrinsics | None = None) -> np.ndarray:
    """3x3 H with [u, v, 1] ~ H [east, north, 1] for points on the ground (up = 0)."""
    k = _intrinsics(pose, intrinsics)
    R = camera_rotation(pose)
    c = np.array([pose.east_m, pose.north_m, pose.up_m])
    return k.matrix() @ np.column_stack([R[:, 0], R[:, 1], -R @ c])


def pixel_to_ground(pose: CameraPose, uv: np.ndarray, intrinsics: CameraIntrinsics | None = None) -> np.ndarray:
    """Ground points (..., 2) (east, north) seen at pixels uv (..., 2); NaN above the horizon."""
    k = _intrinsics(pose, intrinsics)
    R = camera_rotation(pose)
    uv = np.asarray(uv, float)
    rays = np.stack([(uv[..., 0] - k.cx_px) / k.fx_px, (uv[..., 1] - k.cy_px) / k.fy_px,
                     np.ones(uv.shape[:-1])], -1) @ R  # camera -> world directions
    dz = rays[..., 2]
    s = np.where(dz < -1e-9, -pose.up_m / np.where(dz < -1e-9, dz, -1.0), np.nan)
    return np.stack([pose.east_m + s * rays[..., 0], pose.north_m + s * rays[..., 1]], -1)


@dataclass(frozen=True, slots=True, eq=False)
class Figure:
    """One person as the renderer needs them."""

    person_id: str
    joints_m: np.ndarray  # (17, 3) ENU
    shirt_bgr: tuple[int, int, int]
    trousers_bgr: tuple[int, int, int]
    skin_bgr: tuple[int, int, int] = SKIN_BGR[0]
    hair_bgr: tuple[int, int, int] = HAIR_BGR[0]


@dataclass(frozen=True, slots=True, eq=False)
class PersonTruth:
    """Ground truth of one person in one frame (only people at least partly in the image)."""

    person_id: str
    box_xyxy: tuple[float, float, float, float]  # clipped to the image
    keypoints: np.ndarray  # (17, 3): x, y px and COCO visibility (0 outside/behind, 1 occluded, 2 visible)
    ground_en_m: tuple[float, float]
    depth_m: float
    visible_fraction: float  # of the 17 keypoints, visible
    truncated: bool  # the box was cut by the image border


@lru_cache(maxsize=4096)
def _shade(c: tuple[int, int, int], f: float) -> tuple[int, int, int]:
    return tuple(int(min(255, max(0, v * f))) for v in c)  # type: ignore[return-value]


class Renderer:
    """Renders frames of a field for any camera pose. Build once per scenario (the texture is cached)."""

    def __init__(self, field_size_m: tuple[float, float] = (40.0, 30.0), *, seed: int = 0,
                 m_per_px: float | None = None, margin_m: float | None = None, sun_azimuth_deg: float = 140.0,
                 sun_elevation_deg: float = 50.0, blur_px: float = 1.2, noise_level: float = 3.0):
        self.field_size_m = (float(field_size_m[0]), float(field_size_m[1]))
        # a texture of at most ~2000 px a side: fine for a small field, coarser for a big one
        self.margin_m = float(margin_m if margin_m is not None else min(30.0, max(12.0, max(field_size_m))))
        span = max(self.field_size_m) + 2 * self.margin_m
        self.m_per_px = float(m_per_px if m_per_px is not None else max(0.02, span / 2000))
        az, el = math.radians(sun_azimuth_deg), math.radians(sun_elevation_deg)
        self.sun = np.array([math.cos(el) * math.sin(az), math.cos(el) * math.cos(az), math.sin(el)])
        self.seed = seed
        self.blur_px = float(blur_px)
        self.noise_level = float(noise_level)
        self._noise: list | None = None

    @cached_property
    def texture(self) -> np.ndarray:
        """The field's texture, built on the first frame that needs a picture."""
        return self._make_texture(np.random.default_rng([self.seed, 41]))

    # --- the ground
    def _make_texture(self, rng: np.random.Generator) -> np.ndarray:
        import cv2

        fe, fn = self.field_size_m
        W = int(round((fe + 2 * self.margin_m) / self.m_per_px))
        Hh = int(round((fn + 2 * self.margin_m) / self.m_per_px))
        e = (np.arange(W) + 0.5) * self.m_per_px - (fe / 2 + self.margin_m)
        n = (fn / 2 + self.margin_m) - (np.arange(Hh) + 0.5) * self.m_per_px
        E, N = np.meshgrid(e, n)
        inside = (np.abs(E) <= fe / 2) & (np.abs(N) <= fn / 2)
        low = cv2.resize(rng.standard_normal((Hh // 40 + 2, W // 40 + 2)).astype(np.float32), (W, Hh),
                         interpolation=cv2.INTER_CUBIC)
        high = rng.standard_normal((Hh, W)).astype(np.float32)
        stripes = ((np.floor((E + fe / 2) / 5.0) % 2) * 2 - 1).astype(np.float32)
        base = np.where(inside[..., None], np.array([55, 140, 70], np.float32), np.array([60, 110, 95], np.float32))
        lum = 1.0 + 0.08 * low + 0.05 * high + np.where(inside, 0.06 * stripes, 0.0)
        tex = base * lum[..., None]
        # field boundary and centre line (10 cm white), 5 m grid marks (faint crosses)
        px = lambda m: max(1, int(round(m / self.m_per_px)))  # noqa: E731
        img = np.clip(tex, 0, 255).astype(np.uint8)
        to_px = lambda ee, nn: (int(round((ee + fe / 2 + self.margin_m) / self.m_per_px)),  # noqa: E731
                                int(round((fn / 2 + self.margin_m - nn) / self.m_per_px)))
        white = (235, 240, 240)
        cv2.rectangle(img, to_px(-fe / 2, fn / 2), to_px(fe / 2, -fn / 2), white, px(0.12))
        cv2.line(img, to_px(0, fn / 2), to_px(0, -fn / 2), white, px(0.1))
        cv2.circle(img, to_px(0, 0), px(min(fe, fn) / 6), white, px(0.1))
        for ge in np.arange(-fe / 2 + 5, fe / 2, 5.0):
            for gn in np.arange(-fn / 2 + 5, fn / 2, 5.0):
                a, b = to_px(ge - 0.3, gn), to_px(ge + 0.3, gn)
                cv2.line(img, a, b, (200, 220, 210), px(0.06))
                a, b = to_px(ge, gn - 0.3), to_px(ge, gn + 0.3)
                cv2.line(img, a, b, (200, 220, 210), px(0.06))
        return img

    def _ground(self, pose: CameraPose, k: CameraIntrinsics) -> np.ndarray:
        import cv2

        fe, fn = self.field_size_m
        if pose.up_m < MIN_EYE_HEIGHT_M:
            # A camera on the ground sees the ground edge-on: its homography is singular (every ground
            # point lies on the horizon line), and below the ground it would see the field from
            # underneath. A lens is never lower than a centimetre or so: draw the ground from there.
            pose = dataclasses.replace(pose, up_m=MIN_EYE_HEIGHT_M)
        H = ground_homography(pose, k)
        # texture pixel from ground metres
        T = np.array([[1 / self.m_per_px, 0, (fe / 2 + self.margin_m) / self.m_per_px - 0.5],
                      [0, -1 / self.m_per_px, (fn / 2 + self.margin_m) / self.m_per_px - 0.5], [0, 0, 1]])
        M = T @ np.linalg.inv(H)  # image pixel -> texture pixel
        img = cv2.warpPerspective(self.texture, M, (k.width_px, k.height_px), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                  borderMode=cv2.BORDER_CONSTANT, borderValue=OFF_FIELD_BGR)
        # sky: where the pixel's ray does not go down. d_z(u, v) is linear in (u, v).
        R = camera_rotation(pose)
        Kinv = np.linalg.inv(k.matrix())
        a, b, c = (R.T @ Kinv)[2]
        corners = np.array([[0, 0], [k.width_px, 0], [k.width_px, k.height_px], [0, k.height_px]], float)
        dz = corners @ np.array([a, b]) + c
        # The sky starts a little below the horizon (2 % down) and a haze band below it hides the far
        # texture's aliasing. From low down the whole field lies in that band (a person 12 m from a
        # camera 0.2 m up stands 1 % below the horizon): both shrink with the eye height then, so
        # people stand on grass, not on sky. Aerial views (eye above ~2 % of the field's far edge)
        # keep the full offset and band.
        far_m = math.hypot(abs(pose.east_m) + fe / 2 + self.margin_m, abs(pose.north_m) + fn / 2 + self.margin_m)
        low = min(1.0, pose.up_m / (0.02 * far_m))
        if (dz > -0.02 * low).any():
            yy, xx = np.mgrid[0:k.height_px, 0:k.width_px]
            dzi = a * xx + b * yy + c
            sky = dzi > -0.02 * low
            img[sky] = SKY_BGR
            # haze just below the horizon hides the far texture's aliasing
            haze = np.clip((dzi + 0.12 * low) / (0.10 * low), 0, 1)[..., None] * (~sky)[..., None]
            img[:] = (img * (1 - 0.6 * haze) + np.array(SKY_BGR) * 0.6 * haze).astype(np.uint8)
        return img

    # --- people
    def _camera_effects(self, img: np.ndarray, t_s: float) -> np.ndarray:
        """Optics blur and sensor noise: a real camera's picture is never crisp flat colour (and
        detectors trained on photographs find people more readily in one that is not)."""
        import cv2

        img = cv2.GaussianBlur(img, (0, 0), self.blur_px)
        H, W = img.shape[:2]
        if self._noise is None or self._noise[0][0].shape[:2] != (H, W):
            rng = np.random.default_rng([self.seed, 43])
            self._noise = []
            for _ in range(4):
                n = rng.normal(0, self.noise_level, (H, W, 3))
                self._noise.append((np.clip(n, 0, 255).astype(np.uint8), np.clip(-n, 0, 255).astype(np.uint8)))
        pos, neg = self._noise[int(round(t_s * 30)) % len(self._noise)]
        return cv2.subtract(cv2.add(img, pos), neg)

    def render(self, pose: CameraPose, figures: list[Figure], intrinsics: CameraIntrinsics | None = None,
               *, want_image: bool = True) -> tuple[np.ndarray | None, list[PersonTruth]]:
        """The frame (BGR uint8, or None when want_image is False) and its ground truth."""

        k = _intrinsics(pose, intrinsics)
        W, Hh = k.width_px, k.height_px
        img = self._ground(pose, k) if want_image else None
        ids = np.zeros((Hh, W), np.uint16 if len(figures) < 4000 else np.uint32)
        R = camera_rotation(pose)
        cpos = np.array([pose.east_m, pose.north_m, pose.up_m])
        light = R @ self.sun  # the sun's direction in camera axes
        light2 = np.array([light[0], light[1]])
        nl = np.hypot(*light2)
        light2 = light2 / nl if nl > 1e-6 else np.array([0.0, -1.0])
        depths = [float((f.joints_m.mean(0) - cpos) @ R[2]) for f in figures]
        order = np.argsort(depths)[::-1]  # far first
        if want_image:
            self._shadows(img, pose, k, figures)
        proj, facing = {}, {}
        for idx in order:
            f = figures[idx]
            if depths[idx] <= 0.3:
                continue
            uv, z = project(pose, f.joints_m, k)
            proj[idx] = (uv, z)
            if (z <= 0.3).any():
                continue
            m = 0.5 * k.fx_px / float(z.min())  # a generous half-metre around the joints
            if uv[:, 0].max() < -m or uv[:, 1].max() < -m or uv[:, 0].min() > W + m or uv[:, 1].min() > Hh + m:
                continue
            facing[idx] = self._draw_person(img, ids, int(idx) + 1, f, pose, uv, z, k, light2)
        truths = []
        for idx, (uv, z) in proj.items():
            t = self._truth(figures[idx], int(idx) + 1, uv, z, ids, k, facing.get(idx, True))
            if t is not None:
                truths.append(t)
        truths.sort(key=lambda t: t.person_id)
        if img is not None and (self.blur_px > 0 or self.noise_level > 0):
            img = self._camera_effects(img, pose.t_s)
        return img, truths

    def _parts(self, f: Figure, pose: CameraPose, uv: np.ndarray, z: np.ndarray, k: CameraIntrinsics):
        """Drawing primitives of one person, each (depth, kind, data, colour key), far first."""
        j = f.joints_m
        lat = j[J["left_hip"]] - j[J["right_hip"]]
        lat /= max(np.linalg.norm(lat), 1e-6)
        mid_sh = 0.5 * (j[J["left_shoulder"]] + j[J["right_shoulder"]])
        mid_hip = 0.5 * (j[J["left_hip"]] + j[J["right_hip"]])
        up = mid_sh - mid_hip
        up /= max(np.linalg.norm(up), 1e-6)
        fwd = np.cross(lat, up)
        fwd /= max(np.linalg.norm(fwd), 1e-6)
        head = 0.5 * (j[J["left_ear"]] + j[J["right_ear"]]) + 0.03 * up
        waist = mid_sh + 0.55 * (mid_hip - mid_sh)
        extra = np.array([
            j[J["left_shoulder"]] + 0.045 * lat, j[J["right_shoulder"]] - 0.045 * lat,   # 0, 1
            waist - 0.15 * lat, j[J["right_hip"]] - 0.075 * lat, mid_hip - 0.07 * up,  # 2, 3, 4
            j[J["left_hip"]] + 0.075 * lat, waist + 0.15 * lat,                          # 5, 6
            j[J["left_ankle"]] + 0.16 * fwd - 0.04 * up, j[J["right_ankle"]] + 0.16 * fwd - 0.04 * up,  # 7, 8
            head, head + 0.03 * up - 0.035 * fwd, head - 0.1 * up,                       # 9, 10, 11
            mid_sh + 0.02 * up, mid_hip,                                                 # 12, 13
        ])
        euv, ez = project(pose, extra, k)
        if (ez <= 0.3).any():
            return []
        s = k.fx_px
        items = []
        def capsule(pa, pb, za, zb, r, colour, part, bias=0.0):
            zz = 0.5 * (za + zb)
            items.append((zz + bias, "limb", (pa, pb, r * s / zz), colour, PART[part]))
        for a, b, r, colour in LIMBS:
            capsule(uv[J[a]], uv[J[b]], z[J[a]], z[J[b]], r, colour, _LIMB_PART[(a, b)])
        for side, ank, toe in (("left", J["left_ankle"], 7), ("right", J["right_ankle"], 8)):
            capsule(uv[ank], euv[toe], z[ank], ez[toe], 0.045, "shoes", f"{side}_shoe")
        zt = float(ez[[0, 1, 3, 5]].mean())
        items.append((zt + 0.03, "torso", (euv[[0, 1, 2, 3, 4, 5, 6]], euv[12], euv[13], 0.12 * s / zt), "shirt",
                      PART["torso"]))
        capsule(euv[11], euv[9], ez[11], ez[9], 0.055, "skin", "neck", 0.01)
        cam = np.array([pose.east_m, pose.north_m, pose.up_m])
        facing = float(np.dot(fwd, cam - head)) > 0
        items.append((float(ez[9]) - 0.05, "head", (euv[9], euv[10], HEAD_R_M * s / float(ez[9]), facing), "skin",
                      PART["head"]))
        items.sort(key=lambda it: -it[0])
        return items

    def _draw_person(self, img, ids, pid: int, f: Figure, pose, uv, z, k, light2) -> bool:
        """Draws one person (the picture and the id buffer); returns whether they face the camera."""
        import cv2

        colours = {"shirt": f.shirt_bgr, "trousers": f.trousers_bgr, "skin": f.skin_bgr, "shoes": (38, 36, 40)}
        sc = 16  # sub-pixel precision (cv2 shift=4)
        P = lambda p: (int(p[0] * sc + 0.5), int(p[1] * sc + 0.5))  # noqa: E731
        facing = True
        for _, kind, data, part, code in self._parts(f, pose, uv, z, k):
            col = colours[part]
            tag = pid * 16 + code
            if kind == "limb":
                a, b, r_px = data
                t = max(1, int(round(2 * r_px)))
                cv2.line(ids, P(a), P(b), tag, t, cv2.LINE_8, 4)
                if img is not None:
                    cv2.line(img, P(a), P(b), _shade(col, 0.55), t, cv2.LINE_AA, 4)
                    off = light2 * r_px * 0.3
                    cv2.line(img, P(a + off * 0.5), P(b + off * 0.5), _shade(col, 0.8), max(1, int(round(1.5 * r_px))),
                             cv2.LINE_AA, 4)
                    cv2.line(img, P(a + off), P(b + off), _shade(col, 1.05), max(1, int(round(0.9 * r_px))),
                             cv2.LINE_AA, 4)
            elif kind == "torso":
                outline, top, bottom, r_px = data
                poly = np.array([P(p) for p in outline], np.int32)
                t = max(1, int(round(2 * r_px)))
                cv2.fillPoly(ids, [poly], tag, cv2.LINE_8, 4)
                cv2.line(ids, P(top), P(bottom), tag, t, cv2.LINE_8, 4)
                if img is not None:
                    cv2.fillPoly(img, [poly], _shade(col, 0.6), cv2.LINE_AA, 4)
                    cv2.line(img, P(top), P(bottom), _shade(col, 0.62), t, cv2.LINE_AA, 4)
                    c = outline.mean(0)
                    shift = light2 * 0.15 * r_px
                    inner = np.array([P(c + shift + (p - c) * 0.72) for p in outline], np.int32)
                    cv2.fillPoly(img, [inner], _shade(col, 0.85), cv2.LINE_AA, 4)
                    cv2.line(img, P(top + shift), P(bottom + shift), _shade(col, 1.0), max(1, int(round(1.0 * r_px))),
                             cv2.LINE_AA, 4)
            else:  # head: face and hair, in the order the camera sees them
                centre, hair_c, r_px, facing = data
                rr = max(1, int(round(r_px * sc)))
                cv2.circle(ids, P(centre), rr, tag, -1, cv2.LINE_8, 4)
                if img is None:
                    continue
                hair = (P(hair_c), max(1, int(rr * 1.0)), f.hair_bgr)
                face = [(P(centre), rr, _shade(col, 0.75)), (P(centre + light2 * r_px * 0.25), max(1, int(rr * 0.7)),
                                                             _shade(col, 1.0))]
                order = [hair] + face if facing else face + [hair]
                for c, r, colr in order:
                    cv2.circle(img, c, r, colr, -1, cv2.LINE_AA, 4)
        return facing

    def _shadows(self, img, pose, k, figures) -> None:
        import cv2

        if self.sun[2] <= 0.05:
            return
        mask = np.zeros(img.shape[:2], np.uint8)
        drawn = False
        lo, hi = np.array([np.inf, np.inf]), np.array([-np.inf, -np.inf])
        for f in figures:
            j = f.joints_m
            sh = j - self.sun[None, :] * (j[:, 2:3] / self.sun[2])
            sh[:, 2] = 0.0
            uv, z = project(pose, sh, k)
            if (z <= 0.3).any():
                continue
            zz = float(z.mean())
            s = k.fx_px / zz
            lo, hi = np.minimum(lo, uv.min(0) - 0.3 * s), np.maximum(hi, uv.max(0) + 0.3 * s)
            sc = 16
            P = lambda p: (int(p[0] * sc + 0.5), int(p[1] * sc + 0.5))  # noqa: E731
            for a, b, r, _ in LIMBS:
                cv2.line(mask, P(uv[J[a]]), P(uv[J[b]]), 255, max(1, int(2 * r * s)), cv2.LINE_AA, 4)
            quad = np.array([P(uv[J[n]]) for n in ("left_shoulder", "right_shoulder", "right_hip", "left_hip")], np.int32)
            cv2.fillConvexPoly(mask, quad, 255, cv2.LINE_AA, 4)
            hc = 0.5 * (uv[J["left_ear"]] + uv[J["right_ear"]])
            cv2.circle(mask, P(hc), max(1, int(HEAD_R_M * s * sc)), 255, -1, cv2.LINE_AA, 4)
            drawn = True
        if not drawn:
            return
        Hh, W = mask.shape
        x0, y0 = (int(max(0, v)) for v in lo)
        x1, y1 = int(min(W, hi[0] + 1)), int(min(Hh, hi[1] + 1))
        if x1 <= x0 or y1 <= y0:
            return
        sub = img[y0:y1, x0:x1].astype(np.uint16)
        m = mask[y0:y1, x0:x1].astype(np.uint16)
        img[y0:y1, x0:x1] = (sub * (255 - (m * 115) // 255)[..., None] // 255).astype(np.uint8)

    def _truth(self, f: Figure, pid: int, uv, z, ids, k, facing: bool = True) -> PersonTruth | None:
        W, Hh = k.width_px, k.height_px
        front = z > 0.3
        if not front.any():
            return None
        s = k.fx_px / np.maximum(z, 0.3)
        pad = 0.09 * s  # the limbs' thickness around the joints
        hc = 0.5 * (uv[J["left_ear"]] + uv[J["right_ear"]])
        hr = HEAD_R_M * s[J["left_ear"]]
        xs = np.concatenate([uv[front, 0] - pad[front], uv[front, 0] + pad[front], [hc[0] - hr, hc[0] + hr]])
        ys = np.concatenate([uv[front, 1] - pad[front], uv[front, 1] + pad[front], [hc[1] - 1.2 * hr, hc[1] + hr]])
        x0, y0, x1, y1 = xs.min(), ys.min(), xs.max(), ys.max()
        if x1 < 0 or y1 < 0 or x0 >= W or y0 >= Hh:
            return None
        box = (max(0.0, x0), max(0.0, y0), min(float(W), x1), min(float(Hh), y1))
        if box[2] - box[0] < 1 or box[3] - box[1] < 1:
            return None
        kp = np.zeros((17, 3), np.float32)
        kp[:, :2] = uv
        inside = front & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < Hh)
        head_px = (int(np.clip(hc[0], 0, W - 1)), int(np.clip(hc[1], 0, Hh - 1)))
        for i in np.flatnonzero(inside):
            # the face's points sit on the head's rim; whether the head shows is asked at its centre
            x, y = head_px if KEYPOINT_PARTS[COCO17[i]] == ("head",) else (int(uv[i, 0]), int(uv[i, 1]))
            win = ids[max(0, y - 1):y + 2, max(0, x - 1):x + 2]
            own = _OWN[COCO17[i]]
            seen = any(int(v) - pid * 16 in own for v in win.ravel()) and (facing or COCO17[i] not in FACE)
            kp[i, 2] = 2.0 if seen else 1.0
        ground = 0.5 * (f.joints_m[J["left_hip"], :2] + f.joints_m[J["right_hip"], :2])
        depth = float(np.mean(z[front]))
        return PersonTruth(f.person_id, tuple(float(v) for v in box), kp, (float(ground[0]), float(ground[1])),
                           depth, float((kp[:, 2] == 2).sum()) / 17.0,
                           bool(x0 < 0 or y0 < 0 or x1 > W or y1 > Hh))


__all__ = ["Renderer", "Figure", "PersonTruth", "camera_rotation", "project", "ground_homography",
           "pixel_to_ground", "SKIN_BGR", "HAIR_BGR"]
