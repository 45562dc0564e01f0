"""Offline map rasters the user supplies: MBTiles files, XYZ tile folders, georeferenced orthophotos.

Nothing is downloaded, ever: in the field there is often no internet. Each source answers one
question, `ground(origin, half_extent_m, size_px)`: an RGB image of the square of ground
[-half, +half]² metres (east, north) around the mission origin, north up, one pixel row per
north step — the texture of the 3D ground and the base of the 2D map.

- MBTiles (https://github.com/mapbox/mbtiles-spec): sqlite3 `tiles(zoom_level, tile_column,
  tile_row, tile_data)`, rows in TMS order (row 0 at the south), PNG or JPEG tiles in web mercator.
- XYZ folder: `{z}/{x}/{y}.png` (or .jpg/.jpeg/.webp), row 0 at the north (the slippy-map layout).
- Orthophoto: a PNG/JPEG with a world file beside it (`.pgw`, `.jgw`, `.wld`, or the image name +
  `w`), or a GeoTIFF whose ModelPixelScale/ModelTiepoint (or ModelTransformation) tags Pillow reads.
  Coordinates in degrees (EPSG:4326) or web-mercator metres (EPSG:3857); a GeoTIFF says which in its
  GeoKeys, a world file's numbers tell (beyond ±360 they are metres). Other projections (UTM) are
  refused with what to do: `gdalwarp -t_srs EPSG:3857`.

Every failure is a `MapError` with the file and the reason; a corrupt file never crashes the view.
"""
from __future__ import annotations

import math
import sqlite3
from dataclasses import dataclass
from pathlib import Path

import numpy as np

EARTH_RADIUS_M = 6378137.0  # web mercator's sphere
FLAT_EARTH_RADIUS_M = EARTH_RADIUS_M  # ui.model's local flat earth (ENU <-> lat/lon) uses the same sphere
TILE_PX = 256
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".webp")


class MapError(ValueError):
    """A map source that cannot be used, with the file and the reason."""


def _decode(data: bytes, where: str) -> np.ndarray:
    import cv2

    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR) if data else None
    if img is None:
        raise MapError(f"{where}: tile is not a PNG/JPEG/WebP image")
    return img[:, :, ::-1]  # RGB


def _lonlat_grid(origin_lat: float, origin_lon: float, half_m: float, size_px: int) -> tuple[np.ndarray, np.ndarray]:
    """Longitude and latitude of each pixel centre of the ENU square (row 0 = north)."""
    step = 2 * half_m / size_px
    e = -half_m + (np.arange(size_px) + 0.5) * step
    n = half_m - (np.arange(size_px) + 0.5) * step
    lat = origin_lat + np.degrees(n / FLAT_EARTH_RADIUS_M)
    lon = origin_lon + np.degrees(e / (FLAT_EARTH_RADIUS_M * math.cos(math.radians(origin_lat))))
    return np.meshgrid(lon, lat)


def mercator_px(lon: np.ndarray, lat: np.ndarray, zoom: int) -> tuple[np.ndarray, np.ndarray]:
    """Global web-mercator pixel coordinates at a zoom level (x east, y south)."""
    n = TILE_PX * 2 ** zoom
    x = (np.asarray(lon) + 180.0) / 360.0 * n
    lat_r = np.radians(np.clip(lat, -85.05112878, 85.05112878))
    y = (1.0 - np.log(np.tan(lat_r) + 1.0 / np.cos(lat_r)) / math.pi) / 2.0 * n
    return x, y


def _remap(img: np.ndarray, px: np.ndarray, py: np.ndarray) -> np.ndarray:
    import cv2

    out = cv2.remap(img, px.astype(np.float32), py.astype(np.float32), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0))
    return out


class _TileSource:
    """Tiles by (z, x, y-from-north); subclasses say how to fetch one."""

    name = "tiles"
    min_zoom, max_zoom = 0, 22

    def tile(self, z: int, x: int, y: int) -> np.ndarray | None:
        raise NotImplementedError

    def ground(self, origin_lat: float, origin_lon: float, half_m: float, size_px: int) -> np.ndarray:
        # the zoom whose pixels are just finer than the output's
        want_m_px = 2 * half_m / size_px
        m_px0 = 2 * math.pi * EARTH_RADIUS_M * math.cos(math.radians(origin_lat)) / TILE_PX
        z = int(np.clip(math.ceil(math.log2(m_px0 / want_m_px)), self.min_zoom, self.max_zoom))
        lon, lat = _lonlat_grid(origin_lat, origin_lon, half_m, size_px)
        gx, gy = mercator_px(lon, lat, z)
        x0, y0 = int(gx.min() // TILE_PX), int(gy.min() // TILE_PX)
        x1, y1 = int(gx.max() // TILE_PX), int(gy.max() // TILE_PX)
        if (x1 - x0 + 1) * (y1 - y0 + 1) > 256:
            raise MapError(f"{self.name}: {half_m * 2:.0f} m at zoom {z} needs too many tiles")
        mosaic = np.zeros(((y1 - y0 + 1) * TILE_PX, (x1 - x0 + 1) * TILE_PX, 3), np.uint8)
        found = 0
        for ty in range(y0, y1 + 1):
            for tx in range(x0, x1 + 1):
                t = self.tile(z, tx, ty)
                if t is None:
                    continue
                if t.shape[:2] != (TILE_PX, TILE_PX):
                    import cv2

                    t = cv2.resize(t, (TILE_PX, TILE_PX), interpolation=cv2.INTER_AREA)
                found += 1
                mosaic[(ty - y0) * TILE_PX:(ty - y0 + 1) * TILE_PX, (tx - x0) * TILE_PX:(tx - x0 + 1) * TILE_PX] = t
        if not found:
            raise MapError(f"{self.name}: no tile covers the mission origin ({origin_lat:.6f}, {origin_lon:.6f}) "
                           f"at zoom {z} (has zoom {self.min_zoom}-{self.max_zoom})")
        return _remap(mosaic, gx - x0 * TILE_PX, gy - y0 * TILE_PX)


class MBTiles(_TileSource):
    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.name = str(self.path)
        if not self.path.is_file():
            raise MapError(f"{self.path}: no such MBTiles file")
        try:
            self.con = sqlite3.connect(f"file:{self.path}?mode=ro&immutable=1", uri=True, check_same_thread=False)
            z = self.con.execute("SELECT MIN(zoom_level), MAX(zoom_level), COUNT(*) FROM tiles").fetchone()
            self.metadata = dict(self.con.execute("SELECT name, value FROM metadata").fetchall()) \
                if self._has("metadata") else {}
        except sqlite3.DatabaseError as e:
            raise MapError(f"{self.path}: not a readable MBTiles file ({e})") from e
        if not z or not z[2]:
            raise MapError(f"{self.path}: MBTiles file has no tiles")
        fmt = str(self.metadata.get("format", "png")).lower()
        if fmt in ("pbf", "mvt"):
            raise MapError(f"{self.path}: vector tiles (format {fmt}) are not drawn: make a raster MBTiles "
                           "(docs/webview.md)")
        self.min_zoom, self.max_zoom = int(z[0]), int(z[1])

    def _has(self, table: str) -> bool:
        return self.con.execute("SELECT 1 FROM sqlite_master WHERE name = ?", (table,)).fetchone() is not None

    def tile(self, z: int, x: int, y: int) -> np.ndarray | None:
        tms_row = (2 ** z - 1) - y
        try:
            row = self.con.execute("SELECT tile_data FROM tiles WHERE zoom_level=? AND tile_column=? AND tile_row=?",
                                   (z, x, tms_row)).fetchone()
        except sqlite3.DatabaseError as e:
            raise MapError(f"{self.path}: not a readable MBTiles file ({e})") from e
        return None if row is None else _decode(bytes(row[0]), f"{self.path} tile {z}/{x}/{y}")


class XYZFolder(_TileSource):
    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.name = str(self.path)
        if not self.path.is_dir():
            raise MapError(f"{self.path}: no such tile folder")
        zooms = sorted(int(p.name) for p in self.path.iterdir() if p.is_dir() and p.name.isdigit())
        if not zooms:
            raise MapError(f"{self.path}: no {{z}}/{{x}}/{{y}}.png tiles in this folder")
        self.min_zoom, self.max_zoom = zooms[0], zooms[-1]

    def tile(self, z: int, x: int, y: int) -> np.ndarray | None:
        for suf in IMAGE_SUFFIXES:
            p = self.path / str(z) / str(x) / f"{y}{suf}"
            if p.is_file():
                return _decode(p.read_bytes(), str(p))
        return None


@dataclass(frozen=True)
class Orthophoto:
    """An image and its affine pixel -> (x, y) transform, x/y in degrees (4326) or metres (3857)."""

    path: Path
    image: np.ndarray  # RGB
    affine: tuple[float, float, float, float, float, float]  # x = a*col + b*row + c; y = d*col + e*row + f
    crs: str  # "EPSG:4326" or "EPSG:3857"

    name = property(lambda self: str(self.path))

    @classmethod
    def load(cls, path: str | Path) -> "Orthophoto":
        path = Path(path)
        if not path.is_file():
            raise MapError(f"{path}: no such orthophoto")
        if path.suffix.lower() in (".tif", ".tiff"):
            return cls._geotiff(path)
        import cv2

        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise MapError(f"{path}: not an image OpenCV can read")
        wf = _world_file(path)
        if wf is None:
            raise MapError(f"{path}: no world file beside it ({path.with_suffix('.pgw').name} or "
                           f"{path.with_suffix('.wld').name}): the image's place on the ground is unknown")
        try:
            a, d, b, e, c, f = (float(v) for v in wf.read_text().split()[:6])
        except ValueError as err:
            raise MapError(f"{wf}: a world file is six numbers, one a line ({err})") from err
        # the world file's c, f name the *centre* of the top-left pixel; the affine here uses corners
        c, f = c - a / 2 - b / 2, f - d / 2 - e / 2
        crs = "EPSG:4326" if max(abs(c), abs(f)) <= 360 else "EPSG:3857"
        return cls._checked(path, img[:, :, ::-1].copy(), (a, b, c, d, e, f), crs)

    @classmethod
    def _geotiff(cls, path: Path) -> "Orthophoto":
        from PIL import Image, UnidentifiedImageError

        try:
            with Image.open(path) as im:
                tags = im.tag_v2
                rgb = np.asarray(im.convert("RGB")).copy()
        except (UnidentifiedImageError, OSError, ValueError) as err:
            raise MapError(f"{path}: not a TIFF Pillow can read ({err})") from err
        scale, tie, matrix = tags.get(33550), tags.get(33922), tags.get(34264)
        if matrix is not None and len(matrix) >= 8:
            a, b, _, c, d, e, _, f = (float(v) for v in matrix[:8])
        elif scale is not None and tie is not None and len(tie) >= 6:
            sx, sy = float(scale[0]), float(scale[1])
            i, j, x, y = float(tie[0]), float(tie[1]), float(tie[3]), float(tie[4])
            a, b, c, d, e, f = sx, 0.0, x - i * sx, 0.0, -sy, y + j * sy
        else:
            raise MapError(f"{path}: a TIFF without GeoTIFF placement tags (ModelPixelScale + ModelTiepoint)")
        keys = tags.get(34735) or ()
        geokeys = {int(keys[k]): int(keys[k + 3]) for k in range(4, len(keys) - 3, 4)}
        projected, geographic = geokeys.get(3072), geokeys.get(2048)
        if projected in (3857, 900913, 3785):
            crs = "EPSG:3857"
        elif projected is None and (geographic in (4326, None)):
            crs = "EPSG:4326" if max(abs(c), abs(f)) <= 360 else "EPSG:3857"
        else:
            raise MapError(f"{path}: projection EPSG:{projected or geographic} is not drawn: reproject it first "
                           "(gdalwarp -t_srs EPSG:3857 in.tif out.tif)")
        return cls._checked(path, rgb, (a, b, c, d, e, f), crs)

    @classmethod
    def _checked(cls, path, img, affine, crs) -> "Orthophoto":
        a, b, _c, d, e, _f = affine
        if not all(math.isfinite(v) for v in affine) or abs(a * e - b * d) < 1e-30:
            raise MapError(f"{path}: its placement is degenerate (pixel size {a}, {e})")
        return cls(path, img, tuple(affine), crs)

    def ground(self, origin_lat: float, origin_lon: float, half_m: float, size_px: int) -> np.ndarray:
        lon, lat = _lonlat_grid(origin_lat, origin_lon, half_m, size_px)
        if self.crs == "EPSG:3857":
            x = np.radians(lon) * EARTH_RADIUS_M
            y = np.log(np.tan(math.pi / 4 + np.radians(lat) / 2)) * EARTH_RADIUS_M
        else:
            x, y = lon, lat
        a, b, c, d, e, f = self.affine
        det = a * e - b * d
        col = (e * (x - c) - b * (y - f)) / det - 0.5  # remap samples pixel centres
        row = (-d * (x - c) + a * (y - f)) / det - 0.5
        out = _remap(self.image, col, row)
        if not out.any():
            raise MapError(f"{self.path}: the orthophoto does not cover the mission origin "
                           f"({origin_lat:.6f}, {origin_lon:.6f})")
        return out


def _world_file(img: Path) -> Path | None:
    s = img.suffix.lower()
    names = [img.with_suffix(s[:2] + s[-1] + "w"), img.with_suffix(".wld"), img.with_name(img.name + "w")]
    names += [n.with_suffix(n.suffix.upper()) for n in names]
    return next((n for n in names if n.is_file()), None)


def open_source(path: str | Path):
    """The map source at `path`: an MBTiles file, an XYZ tile folder, or an orthophoto."""
    p = Path(path).expanduser()
    if p.is_dir():
        return XYZFolder(p)
    if p.suffix.lower() == ".mbtiles":
        return MBTiles(p)
    if p.suffix.lower() in IMAGE_SUFFIXES + (".tif", ".tiff"):
        return Orthophoto.load(p)
    if not p.exists():
        raise MapError(f"{p}: no such map file or folder")
    raise MapError(f"{p}: not a map source (an .mbtiles file, a {{z}}/{{x}}/{{y}} tile folder, or a "
                   ".png/.jpg with a world file or a GeoTIFF)")


def compose(sources, origin_lat: float, origin_lon: float, half_m: float, size_px: int) -> np.ndarray:
    """Later sources drawn over earlier ones where they have pixels (tiles under an orthophoto)."""
    out = np.zeros((size_px, size_px, 3), np.uint8)
    for s in sources:
        g = s.ground(origin_lat, origin_lon, half_m, size_px)
        mask = g.any(axis=2)
        out[mask] = g[mask]
    return out
