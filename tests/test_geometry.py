"""The shared shapely helpers: unions that survive rounding slivers, areal parts."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, Point, Polygon

from pipeline.geometry import polygonal, union
from tests.scenes import SLIVER_OUTLINE, SLIVER_TURN_RAD


def _turned_sliver() -> Polygon:
    """The sliver outline turned as the drawing turns it, without its repair."""
    c, s = np.cos(SLIVER_TURN_RAD), np.sin(SLIVER_TURN_RAD)
    return shapely.transform(Polygon(SLIVER_OUTLINE), lambda xy: xy @ np.array([[c, s], [-s, c]]))


@pytest.mark.parametrize("geos_refuses", [False, True])
def test_union_survives_a_sliver_that_geos_refuses(monkeypatch, geos_refuses):
    # GEOS 3.14 refuses this union itself; where another version does not, the fallback is
    # exercised by refusing the floating overlay here
    turned = _turned_sliver()
    room = Polygon([(15, -10), (25, -10), (25, -5), (15, -5)])
    if geos_refuses:
        floating = shapely.union_all

        def refuse_floating(geometries, grid_size=None, **kwargs):
            if grid_size is None:
                raise shapely.errors.GEOSException("TopologyException")
            return floating(geometries, grid_size=grid_size, **kwargs)

        monkeypatch.setattr(shapely, "union_all", refuse_floating)
    merged = union([turned, room])
    assert merged.is_valid
    outside = shapely.make_valid(turned).difference(room).area
    assert merged.area == pytest.approx(room.area + outside, rel=1e-4)


def test_polygonal_keeps_only_the_areas():
    square = Polygon([(0, 0), (1, 0), (1, 1), (0, 1)])
    mixed = shapely.GeometryCollection([square, LineString([(2, 2), (3, 3)]), Point(5, 5)])
    kept = polygonal(mixed)
    assert kept.geom_type == "Polygon" and kept.area == pytest.approx(1.0)
    assert polygonal(LineString([(0, 0), (1, 1)])).is_empty
