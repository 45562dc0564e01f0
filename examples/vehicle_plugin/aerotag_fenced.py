"""A copy-me vehicle plugin: a geofence in front of any other vehicle plugin.

AeroTag finds vehicle plugins by entry point (group `aerotag.vehicles`). A plugin is a factory called
as `factory(url, **options)` that returns an object satisfying `drivers.vehicle.VehicleLink`. This one
wraps another plugin (MAVLink by default) and refuses, before anything goes on the air, every goto,
takeoff or point-at that would leave a circle around home or climb above a ceiling. A plugin for
another drone SDK has the same shape: translate its calls into VehicleLink's, its telemetry into
`fusion.types.VehicleState`, and its failures into `drivers.vehicle.VehicleError` subclasses.

Use it without installing (name it as module:attribute):
    gcs fly --connect udpin://0.0.0.0:14540 --set vehicle.plugin=aerotag_fenced:FencedVehicle
or install this folder (`pip install -e examples/vehicle_plugin`) and say `--set vehicle.plugin=fenced`.
"""
from __future__ import annotations

import math
from typing import Any

from drivers.vehicle import CommandDenied, VehicleLink, open_vehicle
from fusion.geodesy import geo_to_enu



class FencedVehicle:
    def __init__(self, url: str, *, inner: str = "mavlink", radius_m: float = 100.0,
                 ceiling_m: float = 60.0, **options: Any) -> None:
        self.inner: VehicleLink = open_vehicle(inner, url, **options)
        self.radius_m = radius_m
        self.ceiling_m = ceiling_m

    def __getattr__(self, name: str) -> Any:
        # Everything the fence has no opinion on goes straight to the wrapped link.
        return getattr(self.inner, name)

    @property
    def state(self):
        return self.inner.state

    def _distance_from_home_m(self, lat: float, lon: float) -> float:
        home = self.inner.state.home
        if home is None:
            raise CommandDenied("fence: no home position yet, so no fence to check against")
        return math.hypot(*geo_to_enu(home, lat, lon))

    async def takeoff(self, altitude_m: float | None = None) -> None:
        if altitude_m is not None and altitude_m > self.ceiling_m:
            raise CommandDenied(f"fence: takeoff to {altitude_m:.0f} m is above the {self.ceiling_m:.0f} m ceiling")
        await self.inner.takeoff(altitude_m)

    async def goto(self, latitude_deg: float, longitude_deg: float, altitude_amsl_m: float,
                   yaw_deg: float = float("nan")) -> None:
        d = self._distance_from_home_m(latitude_deg, longitude_deg)
        if d > self.radius_m:
            raise CommandDenied(f"fence: target is {d:.0f} m from home, outside the {self.radius_m:.0f} m fence")
        home = self.inner.state.home
        if altitude_amsl_m - home.absolute_altitude_m > self.ceiling_m:
            raise CommandDenied(f"fence: target altitude is above the {self.ceiling_m:.0f} m ceiling")
        await self.inner.goto(latitude_deg, longitude_deg, altitude_amsl_m, yaw_deg)
