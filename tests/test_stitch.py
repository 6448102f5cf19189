"""Room grouping, most-confident contours and floor unions."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline import conventions as cv
from pipeline.data import RoomLayout
from pipeline.posegraph import PoseGraphResult
from pipeline.stitch import ray_contour_hits, stitch_floorplan


def _square(centre, size, pano_id, wTi, confidence=1.0):
    """A square room given in world coordinates, stored in the pano's frame."""
    cx, cy = centre
    h = size / 2
    world = np.array([[cx - h, cy - h], [cx + h, cy - h], [cx + h, cy + h], [cx - h, cy + h]])
    polygon = cv.transform_points(cv.inverse(wTi), world)
    return RoomLayout(pano_id, polygon, np.full(4, confidence), [], 1.5, 2.5, "gt")


def _poses(wTi: dict, components: list[list[str]]) -> PoseGraphResult:
    return PoseGraphResult(
        pano_ids=[p for c in components for p in c],
        components=components,
        wTi=wTi,
        component_of={p: i for i, c in enumerate(components) for p in c},
        accepted=np.zeros(0, bool),
        edges=[],
    )


def test_two_panos_in_one_room_and_one_next_door():
    wTi = {
        "a": cv.pose(1.0, 1.0, 0.3),
        "b": cv.pose(2.5, 2.0, -1.0),
        "c": cv.pose(5.5, 1.5, 2.0),
    }
    layouts = {
        "a": _square((2, 2), 4, "a", wTi["a"]),
        "b": _square((2, 2), 4, "b", wTi["b"]),
        "c": _square((5.6, 2), 3, "c", wTi["c"]),  # 0.1 m wall between the rooms
    }
    floorplan = stitch_floorplan(layouts, _poses(wTi, [["a", "b", "c"]]))
    assert [room.panos for room in floorplan.rooms] == [["a", "b"], ["c"]]
    assert floorplan.room_of == {"a": 0, "b": 0, "c": 1}
    assert floorplan.rooms[0].area_m2 == pytest.approx(16.0, rel=0.01)
    assert floorplan.rooms[1].area_m2 == pytest.approx(9.0, rel=0.01)
    assert floorplan.floors[0].area == pytest.approx(25.0, rel=0.01)


def test_most_confident_contour_wins_per_ray():
    wTi = {"a": cv.pose(0, 0, 0), "b": cv.pose(0.5, 0, 0)}
    # The same room seen twice: b's contour is 0.3 m too large and far less confident.
    layouts = {
        "a": _square((0, 0), 4.0, "a", wTi["a"], confidence=0.9),
        "b": _square((0, 0), 4.6, "b", wTi["b"], confidence=0.2),
    }
    floorplan = stitch_floorplan(layouts, _poses(wTi, [["a", "b"]]))
    assert len(floorplan.rooms) == 1
    assert floorplan.rooms[0].area_m2 == pytest.approx(16.0, rel=0.02)


def test_ray_hits_and_components_stay_apart():
    contour = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    distance, confidence = ray_contour_hits(
        np.zeros(2), np.array([0.0, np.pi / 2]), contour, np.ones(4)
    )
    np.testing.assert_allclose(distance, [1.0, 1.0])
    np.testing.assert_allclose(confidence, [1.0, 1.0])
    wTi = {"a": cv.pose(0, 0, 0), "b": cv.pose(0, 0, 0)}
    layouts = {"a": _square((0, 0), 2, "a", wTi["a"]), "b": _square((0, 0), 3, "b", wTi["b"])}
    floorplan = stitch_floorplan(layouts, _poses(wTi, [["a"], ["b"]]))
    # Separate components never merge rooms, whatever their frames.
    assert sorted(r.component for r in floorplan.rooms) == [0, 1]
    assert floorplan.floors[0].area == pytest.approx(4.0) and floorplan.floors[
        1
    ].area == pytest.approx(9.0)
