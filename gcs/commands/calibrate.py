"""`gcs calibrate VIDEO|DIR -o CAMERA.json [--board 9x6] [--square 0.025] [--charuco DICT --marker M]`: the
camera's intrinsics from checkerboard or ChArUco views (a video of the board moved about, or a folder
of pictures), with OpenCV; the file is what `camera.calibration` reads (docs/vehicle.md, "The camera's
pose"). With --charuco, --board counts the board's squares (not inner corners) and views that show
only part of it count too."""
from __future__ import annotations

import argparse
import sys

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("source", metavar="VIDEO|DIR", help="a video file of the board, or a folder of pictures")
    p.add_argument("-o", "--output", required=True, metavar="CAMERA.json", help="calibration file to write")
    p.add_argument("--board", default=None, metavar="COLSxROWS",
                   help="inner corners of a checkerboard (default 9x6); with --charuco: its squares (default 7x5)")
    p.add_argument("--square", type=float, default=0.025, metavar="M", help="square size, metres (default 0.025)")
    p.add_argument("--charuco", metavar="DICT", default=None,
                   help="a ChArUco board of this ArUco dictionary (e.g. DICT_4X4_50) instead of a checkerboard")
    p.add_argument("--marker", type=float, default=None, metavar="M",
                   help="ChArUco marker size, metres (default 0.75 x --square)")
    p.add_argument("--every", type=int, default=10, metavar="N", help="a video's every Nth frame (default 10)")


def _views(source: str, every: int):
    from pathlib import Path

    import cv2

    p = Path(source)
    if p.is_dir():
        files = sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise ValueError(f"no pictures ({', '.join(IMAGE_SUFFIXES)}) in {p}")
        for f in files:
            img = cv2.imread(str(f))
            if img is not None:
                yield img
        return
    from drivers.video import open_source

    src = open_source(source)
    try:
        for i, frame in enumerate(src.frames()):
            if i % every == 0:
                yield frame.image
    finally:
        src.close()


def run(args: argparse.Namespace) -> int:
    from drivers.calibration import Calibration, save_calibration
    from drivers.video import VideoError
    from fusion.calibration import Charuco, calibrate

    board = args.board or ("7x5" if args.charuco else "9x6")
    try:
        cols, rows = (int(v) for v in board.lower().split("x"))
        if cols < 2 or rows < 2:
            raise ValueError
    except ValueError:
        print(f"gcs calibrate: --board expects COLSxROWS, e.g. 9x6, got '{board}'", file=sys.stderr)
        return 2
    if not args.square > 0:
        print(f"gcs calibrate: --square must be a positive size in metres, got {args.square:g}", file=sys.stderr)
        return 2
    charuco = None
    if args.charuco:
        charuco = Charuco((cols, rows), args.square, args.marker if args.marker else 0.75 * args.square, args.charuco)
        try:
            charuco.board()
        except ValueError as e:
            print(f"gcs calibrate: {e}", file=sys.stderr)
            return 2
    try:
        result = calibrate(_views(args.source, max(1, args.every)), board=(cols, rows), square_m=args.square,
                           charuco=charuco)
    except (ValueError, VideoError) as e:
        print(f"gcs calibrate: {e}", file=sys.stderr)
        return 2
    save_calibration(args.output, Calibration(result.intrinsics, result.dist_coeffs, result.rms_px))
    k = result.intrinsics
    print(f"gcs calibrate: {result.views} views, {k.width_px}x{k.height_px}, fx {k.fx_px:.1f} fy {k.fy_px:.1f} "
          f"cx {k.cx_px:.1f} cy {k.cy_px:.1f} px, k1 {result.dist_coeffs[0]:+.4f}, reprojection rms "
          f"{result.rms_px:.3f} px -> {args.output}")
    return 0
