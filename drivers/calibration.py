"""Camera calibration files: OpenCV's YAML (cv2.FileStorage, as its calibration sample writes) or JSON.

YAML/XML: `camera_matrix` (3x3), `distortion_coefficients` (or `dist_coeffs`), `image_width`,
`image_height`. JSON: {"camera_matrix": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], "dist_coeffs": [...],
"image_width": W, "image_height": H}. `save_calibration` writes the JSON form.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fusion.types import CameraIntrinsics


class CalibrationError(ValueError):
    """A calibration file that is missing, unreadable or does not hold a camera matrix."""


@dataclass(frozen=True)
class Calibration:
    intrinsics: CameraIntrinsics
    dist_coeffs: tuple[float, ...] = ()
    rms_px: float | None = None  # reprojection error of the calibration, when it says


def _from_arrays(k, dist, w, h, where: str, rms=None) -> Calibration:
    k = np.asarray(k, float)
    if k.shape != (3, 3) or not np.isfinite(k).all() or k[0, 0] <= 0 or k[1, 1] <= 0:
        raise CalibrationError(f"{where}: camera_matrix must be a 3x3 matrix with positive focal lengths")
    try:
        w, h = int(w), int(h)
    except (TypeError, ValueError):
        raise CalibrationError(f"{where}: image_width and image_height are needed") from None
    if w <= 0 or h <= 0:
        raise CalibrationError(f"{where}: image size {w}x{h} is not a size")
    d = tuple(float(v) for v in np.asarray(dist if dist is not None else [], float).ravel())
    return Calibration(CameraIntrinsics(w, h, float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]), d),
                       d, None if rms is None else float(rms))


def load_calibration(path: str | Path) -> Calibration:
    p = Path(path)
    if not p.is_file():
        raise CalibrationError(f"calibration file not found: {p}")
    if p.suffix.lower() == ".json":
        try:
            d = json.loads(p.read_text())
            return _from_arrays(d["camera_matrix"], d.get("dist_coeffs", d.get("distortion_coefficients")),
                                d.get("image_width"), d.get("image_height"), str(p), d.get("rms_px"))
        except (json.JSONDecodeError, KeyError, TypeError) as e:
            raise CalibrationError(f"{p}: not a calibration JSON ({e})") from None
    import cv2

    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
    try:
        if not fs.isOpened():
            raise CalibrationError(f"{p}: OpenCV cannot read it as YAML/XML")
        k = fs.getNode("camera_matrix").mat()
        if k is None:
            raise CalibrationError(f"{p}: no camera_matrix")
        dist = fs.getNode("distortion_coefficients").mat()
        if dist is None:
            dist = fs.getNode("dist_coeffs").mat()
        w, h = fs.getNode("image_width").real(), fs.getNode("image_height").real()
        return _from_arrays(k, dist, w, h, str(p))
    except cv2.error as e:
        raise CalibrationError(f"{p}: {e}") from None
    finally:
        fs.release()


def save_calibration(path: str | Path, c: Calibration) -> None:
    k = c.intrinsics
    Path(path).write_text(json.dumps({
        "camera_matrix": k.matrix().tolist(), "dist_coeffs": list(c.dist_coeffs),
        "image_width": k.width_px, "image_height": k.height_px, "rms_px": c.rms_px}, indent=1) + "\n")
