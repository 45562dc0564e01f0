"""OpenCV's lens distortion model on normalised image coordinates (x = (u - cx) / fx, y likewise).

Coefficients in OpenCV's order (k1, k2, p1, p2[, k3[, k4, k5, k6]]): radial k1..k3 over the rational
denominator 1 + k4 r^2 + k5 r^4 + k6 r^6, tangential p1, p2. Fewer coefficients are zeros. Pure numpy,
so fusion/ projects through a calibrated lens without OpenCV.
"""
from __future__ import annotations

import numpy as np

UNDISTORT_ITERATIONS = 20  # as cv2.undistortPoints: the fixed point converges well inside 20 for real lenses


def _coeffs(dist) -> np.ndarray:
    d = np.zeros(8)
    v = np.asarray(dist if dist is not None else (), float).ravel()[:8]
    d[:len(v)] = v
    return d


def has_distortion(dist) -> bool:
    return bool(dist) and bool(np.any(_coeffs(dist) != 0.0))


def distort(xy, dist) -> np.ndarray:
    """(n, 2) ideal (pinhole) normalised points -> where the lens puts them."""
    xy = np.atleast_2d(np.asarray(xy, float))
    k1, k2, p1, p2, k3, k4, k5, k6 = _coeffs(dist)
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    return np.stack([x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
                     y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y], axis=1)


def undistort(xy, dist) -> np.ndarray:
    """(n, 2) normalised points as the lens shows them -> the ideal pinhole points (the inverse of
    `distort`, by OpenCV's fixed-point iteration). NaN where the iteration does not settle (a point
    beyond where the model is one-to-one, far outside the calibrated field)."""
    xy = np.atleast_2d(np.asarray(xy, float))
    k1, k2, p1, p2, k3, k4, k5, k6 = _coeffs(dist)
    x0, y0 = xy[:, 0], xy[:, 1]
    x, y = x0.copy(), y0.copy()
    with np.errstate(all="ignore"):
        for _ in range(UNDISTORT_ITERATIONS):
            r2 = x * x + y * y
            icdist = (1 + r2 * (k4 + r2 * (k5 + r2 * k6))) / (1 + r2 * (k1 + r2 * (k2 + r2 * k3)))
            dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
            dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
            x, y = (x0 - dx) * icdist, (y0 - dy) * icdist
        out = np.stack([x, y], axis=1)
        bad = ~np.isfinite(out).all(axis=1) | (np.linalg.norm(distort(out, dist) - xy, axis=1) > 1e-6)
    out[bad] = np.nan
    return out
