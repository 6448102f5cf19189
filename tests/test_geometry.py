"""The shared shapely helpers: unions that survive rounding slivers, areal parts."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, Point, Polygon

from pipeline.geometry import polygonal, union


def _turned_sliver() -> Polygon:
    # a stitched room's outline, turned as the drawing turns it: three vertices a few
    # 1e-15 m apart now cross, and GEOS's union of it with an overlapping room raised
    # "TopologyException: unable to assign free hole to a shell"
    sliver = Polygon(
        [
            (19.445423613885005, -0.23054463182983764),
            (19.445423613885012, -0.2305446318298436),
            (19.44542361388501, -0.23054463182983653),
            (24.1340547540017, -5.278614427866993),
            (21.110670065695444, -6.131772564170802),
        ]
    )
    c, s = np.cos(-0.3837576987895001), np.sin(-0.3837576987895001)
    return shapely.transform(sliver, lambda xy: xy @ np.array([[c, s], [-s, c]]))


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
