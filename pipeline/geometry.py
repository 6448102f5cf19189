"""Shapely helpers the stages share: the areal part of a geometry, and a union that does
not fail on the slivers rounding leaves in turned or stitched outlines."""

from __future__ import annotations

from collections.abc import Iterable

import shapely
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.base import BaseGeometry

#: the grid of the union's fallback overlay (meters): far below what a floorplan shows
UNION_GRID_M = 1e-4


def union(geometries: Iterable[BaseGeometry]) -> BaseGeometry:
    """The union of the geometries. GEOS's floating overlay can raise a TopologyException
    on nearly coincident edges or an outline that crosses itself by a rounding error; the
    overlay snapped to a 0.1 mm grid cannot, so that is the fallback."""
    geometries = list(geometries)
    try:
        return shapely.union_all(geometries)
    except shapely.errors.GEOSException:
        return shapely.union_all(shapely.make_valid(geometries), grid_size=UNION_GRID_M)


def polygonal(geometry: BaseGeometry) -> BaseGeometry:
    """Only the areal parts (make_valid and unions may add lines or points)."""
    if isinstance(geometry, Polygon | MultiPolygon):
        return geometry
    parts = [g for g in getattr(geometry, "geoms", []) if isinstance(g, Polygon | MultiPolygon)]
    return union(parts) if parts else Polygon()


def valid_polygonal(geometry: BaseGeometry) -> BaseGeometry:
    """The geometry made valid (a self-touching outline, a sliver that crosses itself),
    then only its areal parts."""
    return polygonal(shapely.make_valid(geometry))
