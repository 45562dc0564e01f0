"""Camera calibration from views of a checkerboard or a ChArUco board (OpenCV's Zhang method): the camera
matrix and the lens distortion a photogrammetric station needs when the camera does not say
(CAMERA_INFORMATION) or says too little. A ChArUco board's corners are each named by the markers
beside them, so a view that shows only part of the board (or the board at the picture's edge, where
the distortion is) still counts; a checkerboard view counts only when every corner is seen. cv2 is
imported lazily: image maths on arrays only."""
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


@dataclass(frozen=True)
class Charuco:
    """A ChArUco board: `squares` (cols, rows) of squares, their side and the markers' side in metres,
    the ArUco dictionary's OpenCV name."""
    squares: tuple[int, int] = (7, 5)
    square_m: float = 0.04
    marker_m: float = 0.03
    dictionary: str = "DICT_4X4_50"

    def board(self):
        import cv2

        d = getattr(cv2.aruco, self.dictionary, None)
        if not isinstance(d, int) or not self.dictionary.startswith("DICT_"):
            raise ValueError(f"unknown ArUco dictionary '{self.dictionary}' (e.g. DICT_4X4_50, DICT_5X5_100)")
        if not 0 < self.marker_m < self.square_m:
            raise ValueError(f"the markers ({self.marker_m:g} m) must be smaller than the squares ({self.square_m:g} m)")
        return cv2.aruco.CharucoBoard(self.squares, self.square_m, self.marker_m,
                                      cv2.aruco.getPredefinedDictionary(d))


MIN_CHARUCO_CORNERS = 8  # fewer (or all on one line) say little about the lens


def find_charuco(image: np.ndarray, board) -> tuple[np.ndarray, np.ndarray] | None:
    """(object points (n, 3), image points (n, 2)) of the ChArUco corners seen; None under
    MIN_CHARUCO_CORNERS. `board` is a cv2.aruco.CharucoBoard (Charuco.board())."""
    import cv2

    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    corners, ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(gray)
    if ids is None or corners is None or len(ids) < MIN_CHARUCO_CORNERS:
        return None
    obj, img = board.matchImagePoints(corners, ids)
    obj, img = np.asarray(obj, np.float32).reshape(-1, 3), np.asarray(img, np.float32).reshape(-1, 2)
    if np.linalg.matrix_rank(obj[:, :2] - obj[:, :2].mean(axis=0)) < 2:
        return None  # one row of corners: no plane to solve for
    return obj, img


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
              min_views: int = 5, charuco: Charuco | None = None) -> CalibrationResult:
    """From a checkerboard of `board` inner corners, or the `charuco` board when given. ValueError when
    the board is found in fewer than `min_views` views (or the views disagree in size)."""
    import cv2

    cboard = charuco.board() if charuco is not None else None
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
        if cboard is not None:
            found = find_charuco(image, cboard)
            if found is not None:
                objs.append(found[0])
                imgs.append(found[1])
            continue
        c = find_board(image, board)
        if c is not None:
            objs.append(obj)
            imgs.append(c.astype(np.float32))
    if len(imgs) < min_views:
        what = (f"ChArUco board of {charuco.squares[0]}x{charuco.squares[1]} squares ({charuco.dictionary})"
                if charuco is not None else f"{board[0]}x{board[1]} board")
        raise ValueError(f"the {what} was found in {len(imgs)} of {seen} views; "
                         f"at least {min_views} are needed (tilt it, fill the picture, vary the distance)")
    # k3 free overfits unless the views reach far into the corners: fixed, as usual for non-fisheye lenses
    rms, k, dist, _, _ = cv2.calibrateCamera(objs, imgs, (size[1], size[0]), None, None, flags=cv2.CALIB_FIX_K3)
    d = tuple(float(v) for v in dist.ravel())
    return CalibrationResult(CameraIntrinsics(size[1], size[0], float(k[0, 0]), float(k[1, 1]), float(k[0, 2]),
                                              float(k[1, 2]), d), d, float(rms), len(imgs))
