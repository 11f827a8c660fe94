"""Georeferencing at the edges: the dive's local NED frame <-> WGS84 and projected CRSs, with pyproj.

The local frame is a transverse Mercator on WGS84 whose central meridian passes through the origin (ACFR pose files
since version 2), with x north, y east, z down. Only readers and exporters use this module.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np


@dataclass(frozen=True)
class LocalFrame:
    origin_lat_deg: float
    origin_lon_deg: float

    def __post_init__(self) -> None:
        if not (-90 <= self.origin_lat_deg <= 90 and -180 <= self.origin_lon_deg <= 180):
            raise ValueError(f"origin ({self.origin_lat_deg}, {self.origin_lon_deg}) is not a valid lat/lon")

    @cached_property
    def proj4(self) -> str:
        return (f"+proj=tmerc +lat_0={self.origin_lat_deg!r} +lon_0={self.origin_lon_deg!r} +k=1 +x_0=0 +y_0=0 "
                "+ellps=WGS84 +units=m +no_defs")

    @cached_property
    def _to_local(self):
        from pyproj import Transformer

        return Transformer.from_crs("EPSG:4326", self.proj4, always_xy=True)

    @cached_property
    def _to_geo(self):
        from pyproj import Transformer

        return Transformer.from_crs(self.proj4, "EPSG:4326", always_xy=True)

    def to_north_east(self, lat_deg: np.ndarray, lon_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        e, n = self._to_local.transform(np.asarray(lon_deg, dtype=float), np.asarray(lat_deg, dtype=float))
        return np.asarray(n), np.asarray(e)

    def to_lat_lon(self, north_m: np.ndarray, east_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lon, lat = self._to_geo.transform(np.asarray(east_m, dtype=float), np.asarray(north_m, dtype=float))
        return np.asarray(lat), np.asarray(lon)

    def utm_epsg(self) -> int:
        """EPSG code of the WGS84 UTM zone of the origin."""
        zone = int((self.origin_lon_deg + 180) // 6) % 60 + 1
        return (32600 if self.origin_lat_deg >= 0 else 32700) + zone

    def to_crs(self, north_m: np.ndarray, east_m: np.ndarray, epsg: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Local north/east -> (x, y) = (easting, northing) in a projected CRS (UTM of the origin by default)."""
        from pyproj import Transformer

        t = Transformer.from_crs(self.proj4, f"EPSG:{epsg or self.utm_epsg()}", always_xy=True)
        x, y = t.transform(np.asarray(east_m, dtype=float), np.asarray(north_m, dtype=float))
        return np.asarray(x), np.asarray(y)
