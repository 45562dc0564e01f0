"""The simulated camera's view of a printed checkerboard or ChArUco board held in front of it, for `gcs
calibrate`'s tests: a pinhole camera (no distortion, or the given radial k1) seeing a flat board at a pose."""
from __future__ import annotations

import math

import numpy as np

from fusion.types import CameraIntrinsics


def board_texture(board: tuple[int, int], px_per_square: int = 40) -> np.ndarray:
    """A white-bordered board with (cols+1) x (rows+1) squares: `board` inner corners."""
    cols, rows = board[0] + 1, board[1] + 1
    img = np.full(((rows + 2) * px_per_square, (cols + 2) * px_per_square), 255, np.uint8)
    for r in range(rows):
        for c in range(cols):
            if (r + c) % 2 == 0:
                y, x = (r + 1) * px_per_square, (c + 1) * px_per_square
                img[y:y + px_per_square, x:x + px_per_square] = 0
    return img


def render_board(k: CameraIntrinsics, *, board: tuple[int, int] = (9, 6), square_m: float = 0.025,
                 distance_m: float = 0.5, tilt_deg: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 offset_m: tuple[float, float] = (0.0, 0.0), k1: float = 0.0, seed: int = 0,
                 charuco=None) -> np.ndarray:
    """BGR view of the board (centred at offset, distance_m ahead, tilted about x, y, z), grey background.
    With `charuco` (fusion.calibration.Charuco) that board, printed with a square's white margin."""
    import cv2

    ppsq = 40
    if charuco is not None:
        cols, rows = charuco.squares
        square_m = charuco.square_m
        tex = charuco.board().generateImage(((cols + 2) * ppsq, (rows + 2) * ppsq), marginSize=ppsq)
    else:
        tex = board_texture(board, ppsq)
    m_per_px = square_m / ppsq
    ax, ay, az = (math.radians(a) for a in tilt_deg)
    rx = np.array([[1, 0, 0], [0, math.cos(ax), -math.sin(ax)], [0, math.sin(ax), math.cos(ax)]])
    ry = np.array([[math.cos(ay), 0, math.sin(ay)], [0, 1, 0], [-math.sin(ay), 0, math.cos(ay)]])
    rz = np.array([[math.cos(az), -math.sin(az), 0], [math.sin(az), math.cos(az), 0], [0, 0, 1]])
    r = rz @ ry @ rx
    h_, w_ = tex.shape
    centre = np.array([w_ / 2 * m_per_px, h_ / 2 * m_per_px, 0.0])
    t = np.array([offset_m[0], offset_m[1], distance_m]) - r @ centre
    # texture pixel (u, v) -> board metres (u, v) * m_per_px -> camera -> image
    h = k.matrix() @ np.stack([r[:, 0] * m_per_px, r[:, 1] * m_per_px, t], axis=1)
    img = cv2.warpPerspective(tex, h, (k.width_px, k.height_px), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=128)
    if k1:
        ys, xs = np.mgrid[0:k.height_px, 0:k.width_px].astype(np.float32)
        xn, yn = (xs - k.cx_px) / k.fx_px, (ys - k.cy_px) / k.fy_px
        # OpenCV's radial model: distorted = undistorted * (1 + k1 r_u^2). Each distorted pixel shows the
        # undistorted picture where that holds (a fixed point, a few iterations from r_d)
        xu, yu = xn.copy(), yn.copy()
        for _ in range(8):
            s = 1.0 / (1.0 + k1 * (xu * xu + yu * yu))
            xu, yu = xn * s, yn * s
        img = cv2.remap(img, xu * k.fx_px + k.cx_px, yu * k.fy_px + k.cy_px, cv2.INTER_LINEAR, borderValue=128)
    rng = np.random.default_rng(seed)
    img = np.clip(img.astype(np.float32) + rng.normal(0, 2.0, img.shape), 0, 255).astype(np.uint8)
    return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
