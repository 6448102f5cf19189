"""Stage "stitch": rooms from the localized panos, and the floor as their union.

1. Place every localized pano's layout in its component's frame.
2. Group panos into rooms: two panos of a component share a room when their
   placed layouts overlap with IoU >= ``ROOM_IOU`` (transitively).
3. A room's shape is the union of its members' placed layouts: each pano sees the floor
   that furniture or a corner hides from another, and what one pano saw as floor is floor.
4. The floor of a component is the union of its room shapes (shapely).

Taking each wall from the member most confident of it loses floor that a less confident
view saw, and was no better (``docs/experiments.md``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import Polygon
from shapely.geometry.base import BaseGeometry

from pipeline import conventions as cv
from pipeline.data import RoomLayout
from pipeline.geometry import polygonal, union
from pipeline.posegraph import PoseGraphResult, connected_components

ROOM_IOU = 0.5


@dataclass
class Room:
    room: int
    component: int
    panos: list[str]
    shape: BaseGeometry  # Polygon or MultiPolygon, component frame, meters

    @property
    def area_m2(self) -> float:
        return float(self.shape.area)


@dataclass
class Floorplan:
    rooms: list[Room]
    floors: dict[int, BaseGeometry]  # component -> union of its rooms
    room_of: dict[str, int]  # pano_id -> room


def _valid(polygon: np.ndarray) -> BaseGeometry:
    return shapely.make_valid(Polygon(polygon))


def placed_contour(layout: RoomLayout, wTi: np.ndarray) -> np.ndarray:
    return cv.transform_points(wTi, layout.polygon)


def group_rooms(
    pano_ids: list[str], placed: dict[str, BaseGeometry], min_iou: float = ROOM_IOU
) -> list[list[str]]:
    """Panos whose placed layouts overlap with IoU >= min_iou share a room (transitively)."""
    pairs = []
    for i, a in enumerate(pano_ids):
        for b in pano_ids[i + 1 :]:
            shape_a, shape_b = placed[a], placed[b]
            if not shape_a.intersects(shape_b):
                continue
            union_area = shape_a.union(shape_b).area
            if union_area > 0 and shape_a.intersection(shape_b).area / union_area >= min_iou:
                pairs.append((a, b))
    return connected_components(pano_ids, pairs)


def stitch_floorplan(
    layouts: dict[str, RoomLayout],
    poses: PoseGraphResult,
    progress: Callable[[float], None] | None = None,
) -> Floorplan:
    rooms: list[Room] = []
    floors: dict[int, BaseGeometry] = {}
    room_of: dict[str, int] = {}
    for component, members in enumerate(poses.components):
        placed = {p: _valid(placed_contour(layouts[p], poses.wTi[p])) for p in members}
        component_rooms = []
        for group in group_rooms(members, placed):
            shape = union([placed[p] for p in group])
            room = Room(len(rooms), component, group, polygonal(shape))
            rooms.append(room)
            component_rooms.append(room)
            for p in group:
                room_of[p] = room.room
        floors[component] = polygonal(union([r.shape for r in component_rooms]))
        if progress is not None:
            progress((component + 1) / len(poses.components))
    return Floorplan(rooms, floors, room_of)
