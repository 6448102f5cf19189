"""Stage "stitch": rooms from the localized panos, and the floor as their union.

1. Place every localized pano's layout in its component's frame.
2. Group panos into rooms: two panos of a component share a room when their
   placed layouts overlap with IoU >= ``ROOM_IOU`` (transitively).
3. Per room, the most confident contour: rays cast from each pano centre hit
   every member's contour; per ray the hit with the highest confidence wins.
   The room shape is the union of the polygons those winning hits trace and of
   the region inside every member's contour (rays miss what a corner hides).
4. The floor of a component is the union of its room shapes (shapely).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.base import BaseGeometry

from pipeline import conventions as cv
from pipeline.data import RoomLayout
from pipeline.posegraph import PoseGraphResult, connected_components

ROOM_IOU = 0.5
RAYS_PER_PANO = 360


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


def ray_contour_hits(
    origin: np.ndarray, angles: np.ndarray, contour: np.ndarray, confidence: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Nearest hit of each ray with a closed contour, and the confidence interpolated there.

    Returns (distance (R,), confidence (R,)); rays that miss get distance inf, confidence -1.
    """
    start = contour - origin
    end = np.roll(contour, -1, axis=0) - origin
    direction = np.stack([np.cos(angles), np.sin(angles)], axis=1)  # (R, 2)
    edge = end - start  # (M, 2)
    # Solve origin + t * direction = start + s * edge for every ray and edge.
    denominator = (
        direction[:, None, 0] * edge[None, :, 1] - direction[:, None, 1] * edge[None, :, 0]
    )
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (
            start[None, :, 0] * edge[None, :, 1] - start[None, :, 1] * edge[None, :, 0]
        ) / denominator
        s = (
            start[None, :, 0] * direction[:, None, 1] - start[None, :, 1] * direction[:, None, 0]
        ) / denominator
    valid = (np.abs(denominator) > 1e-12) & (t > 1e-6) & (s >= 0.0) & (s <= 1.0)
    t = np.where(valid, t, np.inf)
    best = np.argmin(t, axis=1)
    rows = np.arange(len(angles))
    distance = t[rows, best]
    s_best = np.clip(s[rows, best], 0.0, 1.0)
    hit_confidence = (1 - s_best) * confidence[best] + s_best * np.roll(confidence, -1)[best]
    return distance, np.where(np.isfinite(distance), hit_confidence, -1.0)


def most_confident_shape(
    origins: list[np.ndarray], contours: list[np.ndarray], confidences: list[np.ndarray]
) -> BaseGeometry:
    """Union over origins of the polygon traced by the most confident hit per ray."""
    angles = np.linspace(-np.pi, np.pi, RAYS_PER_PANO, endpoint=False)
    shapes = []
    for origin in origins:
        hits = [
            ray_contour_hits(origin, angles, c, w)
            for c, w in zip(contours, confidences, strict=True)
        ]
        distance = np.stack([h[0] for h in hits])  # (contours, rays)
        confidence = np.stack([h[1] for h in hits])
        best = np.argmax(confidence, axis=0)
        chosen = distance[best, np.arange(len(angles))]
        ok = np.isfinite(chosen)
        if ok.sum() < 3:
            continue
        points = origin + chosen[ok, None] * np.stack(
            [np.cos(angles[ok]), np.sin(angles[ok])], axis=1
        )
        shapes.append(_valid(points))
    # Rays see only the star-shaped part around each origin; the region that every
    # member's contour calls interior (e.g. the far leg of an L) is kept too.
    consensus = shapely.intersection_all([_valid(c) for c in contours])
    return shapely.union_all([*shapes, consensus])


def _polygonal(geometry: BaseGeometry) -> BaseGeometry:
    """Keep only the areal parts (make_valid and unions may add lines or points)."""
    if isinstance(geometry, Polygon | MultiPolygon):
        return geometry
    parts = [g for g in getattr(geometry, "geoms", []) if isinstance(g, Polygon | MultiPolygon)]
    return shapely.union_all(parts) if parts else Polygon()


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
            union = shape_a.union(shape_b).area
            if union > 0 and shape_a.intersection(shape_b).area / union >= min_iou:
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
        contours = {p: placed_contour(layouts[p], poses.wTi[p]) for p in members}
        placed = {p: _valid(contours[p]) for p in members}
        component_rooms = []
        for group in group_rooms(members, placed):
            shape = most_confident_shape(
                [poses.wTi[p][:2] for p in group],
                [contours[p] for p in group],
                [layouts[p].confidence for p in group],
            )
            room = Room(len(rooms), component, group, _polygonal(shape))
            rooms.append(room)
            component_rooms.append(room)
            for p in group:
                room_of[p] = room.room
        floors[component] = _polygonal(shapely.union_all([r.shape for r in component_rooms]))
        if progress is not None:
            progress((component + 1) / len(poses.components))
    return Floorplan(rooms, floors, room_of)
