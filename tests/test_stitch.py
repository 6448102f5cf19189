"""Room grouping, rooms as the union of their views, and floor unions."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline import conventions as cv
from pipeline.data import RoomLayout
from pipeline.posegraph import PoseGraphResult
from pipeline.stitch import stitch_floorplan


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


def test_a_room_is_everything_its_panos_saw():
    wTi = {"a": cv.pose(0, 0, 0), "b": cv.pose(0.5, 0, 0.7)}
    # One 4 x 4 room; each pano's layout misses a different corner (furniture, occlusion),
    # and b is far less confident: the floor either one saw is the room's.
    a_world = np.array([[-2, -2], [2, -2], [2, 1], [1, 2], [-2, 2]], float)
    b_world = np.array([[-2, -1], [-1, -2], [2, -2], [2, 2], [-2, 2]], float)
    layouts = {
        "a": RoomLayout("a", cv.transform_points(cv.inverse(wTi["a"]), a_world),
                        np.full(5, 0.9), [], 1.5, 2.5, "gt"),
        "b": RoomLayout("b", cv.transform_points(cv.inverse(wTi["b"]), b_world),
                        np.full(5, 0.2), [], 1.5, 2.5, "gt"),
    }  # fmt: skip
    floorplan = stitch_floorplan(layouts, _poses(wTi, [["a", "b"]]))
    assert len(floorplan.rooms) == 1
    assert floorplan.rooms[0].area_m2 == pytest.approx(16.0, rel=1e-6)


def test_components_stay_apart():
    wTi = {"a": cv.pose(0, 0, 0), "b": cv.pose(0, 0, 0)}
    layouts = {"a": _square((0, 0), 2, "a", wTi["a"]), "b": _square((0, 0), 3, "b", wTi["b"])}
    floorplan = stitch_floorplan(layouts, _poses(wTi, [["a"], ["b"]]))
    # Separate components never merge rooms, whatever their frames.
    assert sorted(r.component for r in floorplan.rooms) == [0, 1]
    assert floorplan.floors[0].area == pytest.approx(4.0) and floorplan.floors[
        1
    ].area == pytest.approx(9.0)
