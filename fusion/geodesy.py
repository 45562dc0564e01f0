"""Geodetic (latitude, longitude, AMSL altitude) <-> local ENU metres about an origin.

Spherical earth (the WGS-84 equatorial radius), equirectangular about the origin: centimetres over a
mission field of a few kilometres, which is all AeroTag measures. One argument order everywhere: the
origin first, then the point. pymap3d would do the ellipsoidal version; it is not a dependency.
"""
from __future__ import annotations

import math

from fusion.types import GeoPoint

EARTH_RADIUS_M = 6378137.0


def geo_to_enu(origin: GeoPoint, lat_deg: float, lon_deg: float) -> tuple[float, float]:
    """(east, north) metres of the point from `origin`."""
    north = math.radians(lat_deg - origin.latitude_deg) * EARTH_RADIUS_M
    east = math.radians(lon_deg - origin.longitude_deg) * EARTH_RADIUS_M * math.cos(math.radians(origin.latitude_deg))
    return east, north


def enu_to_geo(origin: GeoPoint, east_m: float, north_m: float, up_m: float = 0.0) -> GeoPoint:
    """The point `east_m`, `north_m`, `up_m` from `origin` (altitude AMSL: the origin's plus `up_m`)."""
    lat = origin.latitude_deg + math.degrees(north_m / EARTH_RADIUS_M)
    lon = origin.longitude_deg + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(origin.latitude_deg))))
    return GeoPoint(lat, lon, origin.absolute_altitude_m + up_m)
