"""Camera calibration from views of a checkerboard (OpenCV's Zhang method): the camera matrix and the
lens distortion a photogrammetric station needs when the camera does not say (CAMERA_INFORMATION)
or says too little. cv2 is imported lazily: image maths on arrays only."""
from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from fusion.types import CameraIntrinsics


@dataclass(frozen=True)
class CalibrationResult:
    intrinsics: CameraIntrinsics
    dist_coeffs: tuple[float, ...]
    rms_px: float  # reprojection error over every corner used
    views: int  # views the board was found in


def find_board(image: np.ndarray, board: tuple[int, int]) -> np.ndarray | None:
    """The board's inner corners (cols x rows) to sub-pixel accuracy, (n, 2); None when not all are seen."""
    import cv2

    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    ok, corners = cv2.findChessboardCorners(gray, board, flags=cv2.CALIB_CB_ADAPTIVE_THRESH
                                            | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not ok:
        return None
    corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1),
                               (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 40, 1e-3))
    return corners.reshape(-1, 2)


def calibrate(images: Iterable[np.ndarray], *, board: tuple[int, int] = (9, 6), square_m: float = 0.025,
              min_views: int = 5) -> CalibrationResult:
    """ValueError when the board is found in fewer than `min_views` views (or the views disagree in size)."""
    import cv2

    obj = np.zeros((board[0] * board[1], 3), np.float32)
    obj[:, :2] = np.mgrid[0:board[0], 0:board[1]].T.reshape(-1, 2) * square_m
    objs, imgs, size, seen = [], [], None, 0
    for image in images:
        seen += 1
        hw = image.shape[:2]
        if size is None:
            size = hw
        elif hw != size:
            raise ValueError(f"view {seen} is {hw[1]}x{hw[0]}, the first was {size[1]}x{size[0]}: one camera mode only")
        c = find_board(image, board)
        if c is not None:
            objs.append(obj)
            imgs.append(c.astype(np.float32))
    if len(imgs) < min_views:
        raise ValueError(f"the {board[0]}x{board[1]} board was found in {len(imgs)} of {seen} views; "
                         f"at least {min_views} are needed (tilt it, fill the picture, vary the distance)")
    # k3 free overfits unless the views reach far into the corners: fixed, as usual for non-fisheye lenses
    rms, k, dist, _, _ = cv2.calibrateCamera(objs, imgs, (size[1], size[0]), None, None, flags=cv2.CALIB_FIX_K3)
    d = tuple(float(v) for v in dist.ravel())
    return CalibrationResult(CameraIntrinsics(size[1], size[0], float(k[0, 0]), float(k[1, 1]), float(k[0, 2]),
                                              float(k[1, 2]), d), d, float(rms), len(imgs))
