"""Procedural homes: one floor of rooms, walls with thickness, doors, openings, windows, panos.

Everything is in the world frame of ``pipeline.conventions`` (meters, x right, y up).
The floor footprint is cut into convex cells by a binary space partition (mostly
axis-aligned cuts, a few tilted ones), a few neighbouring cells are merged into L
and T shapes, corners are chamfered and bay windows added; a room's polygon is
its cell shrunk by half a wall thickness, so two neighbouring rooms are one wall
thickness apart and a door is a short passage through that wall.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from shapely.geometry import LineString, MultiPoint, Point, Polygon
from shapely.geometry.base import BaseGeometry
from shapely.geometry.polygon import orient
from shapely.ops import unary_union

ROOM_TYPES = (
    "bedroom",
    "bathroom",
    "closet",
    "kitchen",
    "living room",
    "dining room",
    "hallway",
    "garage",
)
#: Room types that may flow into each other through wide openings (open plan).
PUBLIC_TYPES = ("kitchen", "living room", "dining room", "hallway")
FLOOR_MATERIALS = ("wood", "tile", "carpet", "concrete")

MIN_CELL_WIDTH_M = 1.6
PANO_WALL_CLEARANCE_M = 0.4
#: a room narrower than this has no room for a camera inside it
MIN_CAMERA_ROOM_WIDTH_M = 2 * PANO_WALL_CLEARANCE_M + 0.3
#: boxes stand this far in front of their wall
BUILT_IN_WALL_GAP_M = 0.03


@dataclass
class GenOptions:
    rooms: int = 6
    panos_per_room: tuple[int, int] = (1, 3)
    furnished: bool = False
    #: every interior door this wide (as in real homes, where most doors share one width);
    #: None: each door drawn from 0.7-1.0 m
    door_width_m: float | None = None
    #: chance that a cell is cut exactly in half, which makes twin rooms
    twin_share: float = 0.0
    #: kitchen counters, bathroom vanities and tubs in every home, furnished or not; a pano's
    #: layout then follows their fronts (``Home.layout_polygon``)
    built_ins: bool = False
    #: hallways as narrow as real ones (1.1-1.45 m between the walls), the rest of a wide
    #: hallway cell joining a neighbour (``_corridors``)
    corridors: bool = False
    #: chance that a closet is photographed from its doorway, as real closets and pantries
    #: are: the camera stands from just inside the door to 0.8 m beyond it, outside the room
    #: it photographs (``_doorway_camera``)
    doorway_share: float = 0.0
    #: chance that a bedroom or kitchen has a closet or pantry as small as real ones (about
    #: 0.7-2.2 m² of floor) carved from one of its corners (``_small_closets``); too narrow to
    #: stand a camera in, each is photographed from its doorway
    small_closet_share: float = 0.0


@dataclass
class Room:
    index: int
    label: str
    polygon: np.ndarray  # (N, 2) interior floor-wall boundary, world, counter-clockwise
    ceiling_m: float
    floor_material: str
    cell: Polygon  # the wall-centreline cell (polygon grown by half a wall thickness)
    #: ceiling rise per meter (world x, y); zero for a flat ceiling. ``ceiling_m`` is its lowest.
    ceiling_slope: np.ndarray = field(default_factory=lambda: np.zeros(2))

    @property
    def shape(self) -> Polygon:
        return Polygon(self.polygon)

    @property
    def ceiling_plane(self) -> tuple[float, np.ndarray]:
        """(z0, gradient): the ceiling height at world point p is z0 + gradient . p."""
        low = float(np.min(self.polygon @ self.ceiling_slope))
        return self.ceiling_m - low, self.ceiling_slope

    def ceiling_at(self, points: np.ndarray) -> np.ndarray:
        z0, gradient = self.ceiling_plane
        return z0 + np.asarray(points) @ gradient


@dataclass
class Wdo:
    """A door, window or opening. ``faces[room]`` is its (2, 2) segment on that room's polygon."""

    kind: str  # "door" | "window" | "opening"
    rooms: tuple[int, ...]  # one room (window, exterior door) or two (passage)
    faces: dict[int, np.ndarray]
    bottom_m: float
    top_m: float
    leaf: np.ndarray | None = None  # (2, 2) open door leaf, world; hinge first
    leaf_room: int | None = None

    @property
    def exterior(self) -> bool:
        return len(self.rooms) == 1


@dataclass
class Box:
    """A furniture-like box standing on the floor of a room."""

    room: int
    corners: np.ndarray  # (4, 2) counter-clockwise; corners[0:2] along the wall
    height_m: float
    colour: tuple[float, float, float]
    #: fixed to the wall (a kitchen counter, a vanity, a tub): annotations of a room's
    #: floor-wall boundary follow its front, as they do in real homes' layouts
    built_in: bool = False


@dataclass
class PanoSpec:
    stem: str
    room: int
    wTi: np.ndarray  # (x, y, yaw) in the world
    #: index of the door this pano photographs its room through, the camera standing in
    #: the doorway or beyond it; None: the camera stands inside its room
    doorway: int | None = None


@dataclass
class Home:
    seed: int
    rooms: list[Room]
    wdos: list[Wdo]
    boxes: list[Box]
    panos: list[PanoSpec]
    camera_height_m: float
    wall_thickness_m: float
    #: complete-room group of each room (rooms joined by openings share a group)
    groups: list[int] = field(default_factory=list)

    def room_wdos(self, room: int) -> list[tuple[Wdo, np.ndarray]]:
        return [(w, w.faces[room]) for w in self.wdos if room in w.faces]

    def layout_polygon(self, room: int) -> np.ndarray:
        """The room's outline as its layout is annotated: the walls, and the fronts of the
        built-ins standing against them (world frame, counter-clockwise). A room without
        built-ins returns its own ``polygon`` array, the very object."""
        shape = self.rooms[room].shape
        fixed = [b for b in self.boxes if b.room == room and b.built_in]
        if not fixed:
            return self.rooms[room].polygon
        footprints = []
        for box in fixed:
            # pushed back through the gap to the wall, so the front is all that is left
            back = box.corners[0] - box.corners[3]
            back = back / np.linalg.norm(back) * 2 * BUILT_IN_WALL_GAP_M
            footprints.append(Polygon(box.corners + np.array([back, back, [0, 0], [0, 0]])))
        # runs a hand's width apart read as one (an L-shaped counter, a vanity beside a tub)
        closed = unary_union(footprints).buffer(0.06, join_style=2).buffer(-0.06, join_style=2)
        shape = shape.difference(closed)
        if shape.geom_type != "Polygon":  # never split a room; keep the largest part
            shape = max(shape.geoms, key=lambda g: g.area)
        return clean_ring(shape)

    def pano_space(self, pano: int) -> Polygon:
        """The floor a pano's camera stands on and sees: its room, or for a capture from a
        doorway, its room, the door's passage and the room outside, as one polygon (world)."""
        spec = self.panos[pano]
        if spec.doorway is None:
            return self.rooms[spec.room].shape
        space = door_space(self.rooms, self.wdos[spec.doorway])
        # the pieces meet along the door's faces: close the seams
        return Polygon(clean_ring(space.buffer(1e-4, join_style=2).buffer(-1e-4, join_style=2)))


def door_space(rooms: list[Room], door: Wdo) -> BaseGeometry:
    """The floor of the two rooms of an interior door and of the passage between them (a
    shapely geometry; the pieces touch along the door's faces)."""
    passage = MultiPoint(np.vstack(list(door.faces.values()))).convex_hull
    return unary_union([rooms[k].shape for k in door.rooms] + [passage])


# ---------------------------------------------------------------- polygon helpers


def clean_ring(polygon: Polygon, tol: float = 1e-7) -> np.ndarray:
    """Counter-clockwise exterior ring without the closing point, repeats or collinear vertices."""
    ring = np.asarray(orient(polygon, 1.0).exterior.coords)[:-1]
    changed = True
    while changed and len(ring) > 3:
        changed = False
        prev = np.roll(ring, 1, axis=0)
        nxt = np.roll(ring, -1, axis=0)
        a, b = ring - prev, nxt - ring
        cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
        length = np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1)
        bad = (np.abs(cross) <= tol * np.maximum(length, 1e-12)) | (
            np.linalg.norm(a, axis=1) < 1e-6
        )
        if bad.any():
            ring = np.delete(ring, int(np.argmax(bad)), axis=0)
            changed = True
    return ring


def _half_plane(point: np.ndarray, normal: np.ndarray, size: float = 1e3) -> Polygon:
    """The half plane {p : (p - point) . normal >= 0} as a big polygon."""
    normal = normal / np.linalg.norm(normal)
    tangent = np.array([-normal[1], normal[0]])
    c = point
    return Polygon(
        [
            c + tangent * size,
            c - tangent * size,
            c - tangent * size + normal * size,
            c + tangent * size + normal * size,
        ]
    )


def _min_width(polygon: Polygon) -> float:
    rect = np.asarray(polygon.minimum_rotated_rectangle.exterior.coords)
    sides = np.linalg.norm(np.diff(rect, axis=0), axis=1)
    return float(sides.min())


def _shared_segments(a: Polygon, b: Polygon) -> list[np.ndarray]:
    """Straight pieces of boundary shared by two cells, longest first."""
    shared = a.boundary.intersection(b.buffer(1e-5))
    pieces: list[np.ndarray] = []
    geoms = getattr(shared, "geoms", [shared])
    for geom in geoms:
        if geom.geom_type != "LineString" or geom.length < 1e-3:
            continue
        coords = np.asarray(geom.coords)
        # split a polyline into straight runs
        start = 0
        for k in range(1, len(coords) - 1):
            d1 = coords[k] - coords[start]
            d2 = coords[k + 1] - coords[k]
            if abs(d1[0] * d2[1] - d1[1] * d2[0]) > 1e-6 * np.linalg.norm(d1) * np.linalg.norm(d2):
                pieces.append(np.array([coords[start], coords[k]]))
                start = k
        pieces.append(np.array([coords[start], coords[-1]]))
    pieces = [p for p in pieces if np.linalg.norm(p[1] - p[0]) > 1e-3]
    pieces.sort(key=lambda p: -np.linalg.norm(p[1] - p[0]))
    return pieces


def _on_boundary(ring: np.ndarray, points: np.ndarray, tol: float = 1e-7) -> bool:
    boundary = LineString(np.vstack([ring, ring[:1]]))
    return all(boundary.distance(Point(*p)) < tol for p in points)


# ---------------------------------------------------------------- generation


def _split_cells(
    rng: np.random.Generator, footprint: Polygon, n_cells: int, twin_share: float = 0.0
) -> list[Polygon]:
    cells = [footprint]
    attempts = 0
    while len(cells) < n_cells and attempts < 400:
        attempts += 1
        areas = np.array([c.area for c in cells])
        k = int(rng.choice(len(cells), p=areas**2 / np.sum(areas**2)))
        cell = cells[k]
        minx, miny, maxx, maxy = cell.bounds
        horizontal = (maxx - minx) >= (maxy - miny)
        if rng.random() < 0.25:
            horizontal = not horizontal
        normal = np.array([1.0, 0.0]) if horizontal else np.array([0.0, 1.0])
        if rng.random() < 0.06:  # a tilted wall: about one cut in sixteen
            tilt = math.radians(rng.uniform(10, 30)) * rng.choice([-1, 1])
            c, s = math.cos(tilt), math.sin(tilt)
            normal = np.array([c * normal[0] - s * normal[1], s * normal[0] + c * normal[1]])
        # (no draw when twin_share is 0, so other homes stay as they were)
        frac = 0.5 if twin_share and rng.random() < twin_share else rng.uniform(0.3, 0.7)
        centre = np.array([minx + frac * (maxx - minx), miny + frac * (maxy - miny)])
        centre = np.where(normal == 0, np.array(cell.centroid.coords[0]), centre)
        left = cell.intersection(_half_plane(centre, normal))
        right = cell.intersection(_half_plane(centre, -normal))
        if left.geom_type != "Polygon" or right.geom_type != "Polygon":
            continue
        if min(_min_width(left), _min_width(right)) < MIN_CELL_WIDTH_M:
            continue
        if min(left.area, right.area) < 2.5:
            continue
        cells[k : k + 1] = [left, right]
    return cells


def _chamfer(rng: np.random.Generator, cells: list[Polygon], footprint: Polygon) -> None:
    """Cut one corner of the footprint with an angled wall."""
    corners = np.asarray(footprint.exterior.coords)[:-1]
    corner = corners[int(rng.integers(len(corners)))]
    for k, cell in enumerate(cells):
        if cell.distance(Point(*corner)) > 1e-6:
            continue
        cut = rng.uniform(0.8, 1.6)
        centroid = np.asarray(cell.centroid.coords[0])
        normal = centroid - corner
        normal = np.sign(normal) / math.sqrt(2.0)
        clipped = cell.intersection(_half_plane(corner + normal * cut / math.sqrt(2.0), normal))
        if clipped.geom_type == "Polygon" and _min_width(clipped) >= MIN_CELL_WIDTH_M:
            cells[k] = clipped
        return


def _bay(rng: np.random.Generator, cell: Polygon, footprint: Polygon) -> Polygon:
    """Grow a trapezoidal bay out of one long exterior edge of the cell."""
    ring = clean_ring(cell)
    order = rng.permutation(len(ring))
    for i in order:
        a, b = ring[i], ring[(i + 1) % len(ring)]
        length = float(np.linalg.norm(b - a))
        if length < 3.0:
            continue
        d = (b - a) / length
        outward = np.array([d[1], -d[0]])  # ring is CCW: the outside is on the right
        mid = 0.5 * (a + b)
        if footprint.buffer(-1e-4).contains(Point(*(mid + outward * 0.05))):
            continue
        width = rng.uniform(1.6, min(2.8, length - 0.8))
        depth = rng.uniform(0.45, 0.8)
        p0, p1 = mid - d * width / 2, mid + d * width / 2
        q0, q1 = p0 + d * depth + outward * depth, p1 - d * depth + outward * depth
        bay = Polygon([p0, p1, q1, q0])
        return unary_union([cell, bay])
    return cell


def _labels(rng: np.random.Generator, cells: list[Polygon]) -> list[str]:
    n = len(cells)
    areas = np.array([c.area for c in cells])
    widths = np.array([_min_width(c) for c in cells])
    elong = np.array(
        [c.length / 2 / max(w, 1e-3) - w / max(w, 1e-3) for c, w in zip(cells, widths, strict=True)]
    )
    labels = ["bedroom"] * n
    order = list(np.argsort(-areas))

    def shared(i: int, j: int) -> float:
        return cells[i].boundary.intersection(cells[j].buffer(1e-5)).length

    def neighbours_by_size(of: set[int]) -> list[int]:
        # free cells sharing at least 1.5 m of wall with one of ``of``, largest first
        return [k for k in order if k not in taken and any(shared(k, o) >= 1.5 for o in of)]

    labels[order[0]] = "living room"
    taken = {order[0]}
    # the public rooms cluster around the living room, so that they can open onto each other
    if n >= 4:
        k = (neighbours_by_size(taken) or [o for o in order if o not in taken])[0]
        labels[k] = "kitchen"
        taken.add(k)
    if n >= 6 and rng.random() < 0.7:
        near = neighbours_by_size(set(taken))
        if near:
            labels[near[0]] = "dining room"
            taken.add(near[0])
    if n >= 8 and rng.random() < 0.5:
        k = next(o for o in order if o not in taken)
        labels[k] = "garage"
        taken.add(k)
    for _ in range(1 if n < 10 else 2):
        rest = [k for k in np.argsort(-elong) if k not in taken]
        if n >= 5 and rest and elong[rest[0]] > 1.2:
            labels[rest[0]] = "hallway"
            taken.add(rest[0])
    small = [k for k in np.argsort(areas) if k not in taken]
    n_closets = max(0, round(n * 0.12))
    n_baths = max(1, round(n * 0.18)) if n >= 3 else 0
    for k in small[:n_closets]:
        labels[k] = "closet"
    for k in small[n_closets : n_closets + n_baths]:
        labels[k] = "bathroom"
    return labels


def _corridors(
    rng: np.random.Generator, cells: list[Polygon], labels: list[str]
) -> tuple[list[Polygon], list[str]]:
    """Each hallway cell wider than a real hallway cut along its length: a strip 1.35-1.55 m
    wide (1.1-1.45 m between the walls, whatever their thickness) stays the hallway; the rest
    joins the neighbour it shares most wall with or, when none takes it and it is big enough,
    becomes a room of its own (a closet, a bathroom or a bedroom by its size)."""
    cells, labels = list(cells), list(labels)
    for k in [k for k, label in enumerate(labels) if label == "hallway"]:
        minx, miny, maxx, maxy = cells[k].bounds
        along_x = (maxx - minx) >= (maxy - miny)
        normal = np.array([0.0, 1.0]) if along_x else np.array([1.0, 0.0])
        low, high = (miny, maxy) if along_x else (minx, maxx)
        strip = rng.uniform(1.35, 1.55)
        at_low = rng.random() < 0.5
        edge = low + strip if at_low else high - strip
        point = np.array([0.0, edge]) if along_x else np.array([edge, 0.0])
        hall = cells[k].intersection(_half_plane(point, -normal if at_low else normal))
        rest = cells[k].intersection(_half_plane(point, normal if at_low else -normal))
        if hall.geom_type != "Polygon" or rest.geom_type != "Polygon" or rest.area < 0.2:
            continue
        if _min_width(hall) < 1.3:
            continue
        shares = [
            (rest.boundary.intersection(c.buffer(1e-5)).length, j)
            for j, c in enumerate(cells)
            if j != k
        ]
        joined = False
        for length, j in sorted(shares, reverse=True)[:2]:
            union = unary_union([cells[j], rest])
            if length > 0.5 and union.geom_type == "Polygon" and len(clean_ring(union)) <= 10:
                cells[j], cells[k], joined = union, hall, True
                break
        if not joined and _min_width(rest) >= MIN_CELL_WIDTH_M and rest.area >= 2.5:
            cells[k] = hall
            cells.append(rest)
            labels.append(
                "closet" if rest.area < 3.5 else "bathroom" if rest.area < 6.5 else "bedroom"
            )
    return cells, labels


def _small_closets(
    rng: np.random.Generator, cells: list[Polygon], labels: list[str], share: float
) -> tuple[list[Polygon], list[str]]:
    """With chance ``share``, each bedroom or kitchen cell gives up a right-angled corner to
    a closet 1.4-2.3 m by 0.75-1.1 m between wall centrelines, as reach-in closets and
    pantries are; the room left must stay at least ``MIN_CELL_WIDTH_M`` wide."""
    cells, labels = list(cells), list(labels)
    for k in range(len(cells)):
        if labels[k] not in ("bedroom", "kitchen") or rng.random() >= share:
            continue
        ring = clean_ring(cells[k])
        long_side, short_side = rng.uniform(1.4, 2.3), rng.uniform(0.75, 1.1)
        for v in rng.permutation(len(ring)):
            corner = ring[v]
            to_next, to_prev = ring[(v + 1) % len(ring)] - corner, ring[v - 1] - corner
            next_m, prev_m = float(np.linalg.norm(to_next)), float(np.linalg.norm(to_prev))
            u, w = to_next / next_m, to_prev / prev_m
            # a convex right angle of the counter-clockwise ring
            if abs(float(u @ w)) > 1e-6 or u[0] * w[1] - u[1] * w[0] <= 0:
                continue
            along_u, along_w = (
                (long_side, short_side) if rng.random() < 0.5 else (short_side, long_side)
            )
            if next_m - along_u < MIN_CELL_WIDTH_M or prev_m - along_w < MIN_CELL_WIDTH_M:
                continue
            closet = Polygon(
                [
                    corner,
                    corner + u * along_u,
                    corner + u * along_u + w * along_w,
                    corner + w * along_w,
                ]
            )
            rest = cells[k].difference(closet)
            if rest.geom_type != "Polygon" or rest.area < 7.0:
                continue
            cells[k] = Polygon(clean_ring(rest))
            cells.append(closet)
            labels.append("closet")
            break
    return cells, labels


def _needs_doorway_camera(room: Room) -> bool:
    """Too narrow to stand a camera in with ``PANO_WALL_CLEARANCE_M`` to every wall."""
    return _min_width(room.shape) < MIN_CAMERA_ROOM_WIDTH_M


def _floor_material(rng: np.random.Generator, label: str) -> str:
    if label == "garage":
        return "concrete"
    if label in ("bathroom", "kitchen"):
        return "tile" if rng.random() < 0.75 else "wood"
    if label in ("bedroom", "closet"):
        return "carpet" if rng.random() < 0.6 else "wood"
    return "wood" if rng.random() < 0.7 else ("carpet" if rng.random() < 0.5 else "tile")


class _Occupancy:
    """WDO segments already placed on each room's walls, to keep new ones apart."""

    def __init__(self) -> None:
        self.by_room: dict[int, list[LineString]] = {}

    def free(self, room: int, face: np.ndarray, gap: float = 0.15) -> bool:
        line = LineString(face)
        return all(line.distance(o) > gap for o in self.by_room.get(room, []))

    def add(self, room: int, face: np.ndarray) -> None:
        self.by_room.setdefault(room, []).append(LineString(face))


def _place_passage(
    rng: np.random.Generator,
    kind: str,
    i: int,
    j: int,
    segment: np.ndarray,
    rooms: list[Room],
    thickness: float,
    occupancy: _Occupancy,
    door_width_m: float | None = None,
) -> Wdo | None:
    a, b = segment
    length = float(np.linalg.norm(b - a))
    d = (b - a) / length
    normal = np.array([-d[1], d[0]])
    margin = thickness + 0.12
    if kind == "door":
        width = door_width_m if door_width_m is not None else rng.uniform(0.7, 1.0)
    else:
        width = rng.uniform(1.2, 4.0)
    width = min(width, length - 2 * margin - 0.02)
    if width < (0.7 if kind == "door" else 1.2):
        return None
    mid = 0.5 * (a + b)
    # which side of the centreline is room i
    sign_i = 1.0 if rooms[i].cell.contains(Point(*(mid + normal * 1e-3))) else -1.0
    for _ in range(8):
        centre = rng.uniform(margin + width / 2, length - margin - width / 2)
        p0 = a + d * (centre - width / 2)
        p1 = a + d * (centre + width / 2)
        faces = {
            i: np.array([p0, p1]) + normal * sign_i * thickness / 2,
            j: np.array([p0, p1]) - normal * sign_i * thickness / 2,
        }
        if not all(_on_boundary(rooms[k].polygon, faces[k]) for k in (i, j)):
            continue
        if not all(occupancy.free(k, faces[k]) for k in (i, j)):
            continue
        ceiling = min(rooms[i].ceiling_m, rooms[j].ceiling_m)
        if kind == "door":
            top = rng.uniform(2.0, 2.1)
        elif rng.random() < 0.5:
            top = ceiling  # floor to ceiling
        else:
            top = ceiling - rng.uniform(0.2, 0.45)  # a soffit
        for k in (i, j):
            occupancy.add(k, faces[k])
        return Wdo(kind, (i, j), faces, 0.0, float(top))
    return None


def _door_leaf(rng: np.random.Generator, wdo: Wdo, rooms: list[Room]) -> None:
    """An open door leaf, hinged at one end of a face and swung into that room."""
    for room in rng.permutation(list(wdo.rooms)):
        room = int(room)
        if rooms[room].label == "closet" and rng.random() < 0.5:
            continue
        face = wdo.faces[room]
        width = float(np.linalg.norm(face[1] - face[0]))
        inside = rooms[room].shape.buffer(-0.02)
        for end in rng.permutation(2):
            hinge, other = face[end], face[1 - end]
            d = (other - hinge) / width
            for angle_deg in (rng.uniform(75, 100), rng.uniform(150, 170)):
                for sign in (1.0, -1.0):
                    angle = math.radians(angle_deg) * sign
                    c, s = math.cos(angle), math.sin(angle)
                    leaf_dir = np.array([c * d[0] - s * d[1], s * d[0] + c * d[1]])
                    tip = hinge + leaf_dir * (width - 0.02)
                    start = hinge + leaf_dir * 0.05
                    if inside.contains(LineString([start, tip])):
                        wdo.leaf = np.array([hinge + leaf_dir * 0.01, tip])
                        wdo.leaf_room = room
                        return


def _windows(
    rng: np.random.Generator,
    rooms: list[Room],
    footprint: Polygon,
    thickness: float,
    occupancy: _Occupancy,
) -> list[Wdo]:
    wanted = {
        "bedroom": (1, 3),
        "living room": (1, 4),
        "kitchen": (1, 2),
        "dining room": (1, 3),
        "bathroom": (0, 1),
        "closet": (0, 0),
        "hallway": (0, 1),
        "garage": (0, 2),
    }
    inner = footprint.buffer(-1e-4)
    out: list[Wdo] = []
    for room in rooms:
        lo, hi = wanted[room.label]
        count = int(rng.integers(lo, hi + 1))
        ring = room.polygon
        edges = []
        for k in range(len(ring)):
            a, b = ring[k], ring[(k + 1) % len(ring)]
            length = float(np.linalg.norm(b - a))
            d = (b - a) / max(length, 1e-9)
            outward = np.array([d[1], -d[0]])
            if length > 1.0 and not inner.contains(
                Point(*(0.5 * (a + b) + outward * (thickness / 2 + 0.05)))
            ):
                edges.append((a, b, length, d))
        for _ in range(count * 3):
            if count <= 0 or not edges:
                break
            a, b, length, d = edges[int(rng.integers(len(edges)))]
            width = min(rng.uniform(0.5, 2.5), length - 0.42)
            if width < 0.5:
                continue
            start = rng.uniform(0.2, length - 0.2 - width)
            face = np.array([a + d * start, a + d * (start + width)])
            if not occupancy.free(room.index, face, 0.25):
                continue
            sill = rng.uniform(0.85, 1.0) if room.label in ("kitchen", "bathroom") else None
            sill = sill if sill is not None else rng.uniform(0.3, 1.0)
            top = min(rng.uniform(1.9, 2.3), room.ceiling_m - 0.15)
            if top - sill < 0.5:
                sill = top - 0.5
            occupancy.add(room.index, face)
            out.append(Wdo("window", (room.index,), {room.index: face}, float(sill), float(top)))
            count -= 1
    return out


def _exterior_door(
    rng: np.random.Generator,
    rooms: list[Room],
    footprint: Polygon,
    thickness: float,
    occupancy: _Occupancy,
) -> Wdo | None:
    inner = footprint.buffer(-1e-4)
    candidates = [r for r in rooms if r.label in ("living room", "hallway", "kitchen", "garage")]
    for room in rng.permutation(len(candidates)):
        room = candidates[int(room)]
        ring = room.polygon
        for k in rng.permutation(len(ring)):
            a, b = ring[k], ring[(k + 1) % len(ring)]
            length = float(np.linalg.norm(b - a))
            d = (b - a) / max(length, 1e-9)
            outward = np.array([d[1], -d[0]])
            if length < 1.8 or inner.contains(
                Point(*(0.5 * (a + b) + outward * (thickness / 2 + 0.05)))
            ):
                continue
            width = rng.uniform(0.8, 1.0)
            start = rng.uniform(0.3, length - 0.3 - width)
            face = np.array([a + d * start, a + d * (start + width)])
            if occupancy.free(room.index, face, 0.25):
                occupancy.add(room.index, face)
                return Wdo("door", (room.index,), {room.index: face}, 0.0, rng.uniform(2.0, 2.1))
    return None


def _connect(
    rng: np.random.Generator,
    rooms: list[Room],
    thickness: float,
    occupancy: _Occupancy,
    door_width_m: float | None = None,
) -> list[Wdo]:
    """Doors and openings: a random spanning tree of the adjacency graph, plus a few loops."""
    n = len(rooms)
    shared: dict[tuple[int, int], list[np.ndarray]] = {}
    for i in range(n):
        for j in range(i + 1, n):
            if rooms[i].cell.distance(rooms[j].cell) > 1e-6:
                continue
            segments = [s for s in _shared_segments(rooms[i].cell, rooms[j].cell)]
            segments = [
                s for s in segments if np.linalg.norm(s[1] - s[0]) >= 0.7 + 2 * thickness + 0.3
            ]
            if segments:
                shared[(i, j)] = segments

    def cost(i: int, j: int) -> float:
        li, lj = rooms[i].label, rooms[j].label
        c = rng.uniform(0.0, 1.0)
        if "hallway" in (li, lj) or "living room" in (li, lj):
            c -= 0.6
        if "closet" in (li, lj) and "bedroom" in (li, lj):
            c -= 0.8
        if li in ("closet", "bathroom") and lj in ("closet", "bathroom"):
            c += 2.0
        if "garage" in (li, lj) and not {"kitchen", "hallway"} & {li, lj}:
            c += 1.0
        return c

    def kind_for(i: int, j: int) -> str:
        if (
            rooms[i].label in PUBLIC_TYPES
            and rooms[j].label in PUBLIC_TYPES
            and rng.random() < 0.85
        ):
            return "opening"
        return "door"

    wdos: list[Wdo] = []
    start = int(np.argmax([r.cell.area for r in rooms]))
    connected = {start}
    edges = {key: cost(*key) for key in shared}
    closets_used: set[int] = set()
    while len(connected) < n:
        frontier = [
            (c, key)
            for key, c in edges.items()
            if (key[0] in connected) != (key[1] in connected)
            and not any(k in closets_used for k in key if rooms[k].label == "closet")
        ]
        if not frontier:
            return []  # disconnected cells: the caller draws another home
        frontier.sort(key=lambda item: item[0])
        placed = False
        for _, (i, j) in frontier:
            kind = kind_for(i, j)
            for segment in shared[(i, j)]:
                wdo = _place_passage(
                    rng, kind, i, j, segment, rooms, thickness, occupancy, door_width_m
                )
                if wdo is None and kind == "opening":
                    wdo = _place_passage(
                        rng, "door", i, j, segment, rooms, thickness, occupancy, door_width_m
                    )
                if wdo is not None:
                    break
            if wdo is None:
                continue
            wdos.append(wdo)
            connected |= {i, j}
            for k in (i, j):
                if rooms[k].label == "closet":
                    closets_used.add(k)
            del edges[(i, j)]
            placed = True
            break
        if not placed:
            return []
    # a few extra connections make loops, as real homes have
    for (i, j), _c in sorted(edges.items(), key=lambda item: item[1]):
        if rooms[i].label == "closet" or rooms[j].label == "closet":
            continue
        public = rooms[i].label in PUBLIC_TYPES and rooms[j].label in PUBLIC_TYPES
        if rng.random() < (0.6 if public else 0.15):
            wdo = _place_passage(
                rng,
                kind_for(i, j),
                i,
                j,
                shared[(i, j)][0],
                rooms,
                thickness,
                occupancy,
                door_width_m,
            )
            if wdo is not None:
                wdos.append(wdo)
    return wdos


def _against_wall(
    rng: np.random.Generator,
    room: Room,
    width: tuple[float, float],
    depth: tuple[float, float],
    avoid: list,
    placed: list[Polygon],
) -> np.ndarray | None:
    """Corners of a box of a random width and depth against a random wall of ``room`` that
    keeps clear of doors and leaves (``avoid``) and of the boxes already ``placed``."""
    ring = room.polygon
    k = int(rng.integers(len(ring)))
    a, b = ring[k], ring[(k + 1) % len(ring)]
    length = float(np.linalg.norm(b - a))
    if length < max(1.0, width[0] + 0.2):
        return None
    d = (b - a) / length
    inward = np.array([-d[1], d[0]])
    w = rng.uniform(width[0], min(width[1], length - 0.2))
    depth_m = rng.uniform(*depth)
    start = rng.uniform(0.05, length - 0.05 - w)
    p0 = a + d * start + inward * BUILT_IN_WALL_GAP_M
    corners = np.array([p0, p0 + d * w, p0 + d * w + inward * depth_m, p0 + inward * depth_m])
    poly = Polygon(corners)
    if not room.shape.buffer(-0.01).contains(poly):
        return None
    if any(poly.distance(o) < 0.5 for o in avoid) or any(poly.distance(o) < 0.1 for o in placed):
        return None
    return corners


#: built-in fixtures per room type: (width, depth, height range m, colours, how many)
BUILT_INS = {
    "kitchen": [
        ((0.8, 3.5), (0.55, 0.65), (0.88, 0.92),
         [(0.85, 0.85, 0.83), (0.55, 0.33, 0.15), (0.35, 0.36, 0.38), (0.7, 0.5, 0.3)], (1, 3)),
    ],
    "bathroom": [
        ((0.6, 1.6), (0.5, 0.6), (0.78, 0.9),
         [(0.9, 0.9, 0.88), (0.55, 0.33, 0.15), (0.75, 0.6, 0.4)], (1, 1)),
        ((1.4, 1.7), (0.7, 0.8), (0.45, 0.6), [(0.93, 0.93, 0.92)], (0, 1)),
    ],
}  # fmt: skip


def _boxes(
    rng: np.random.Generator,
    rooms: list[Room],
    wdos: list[Wdo],
    camera_height: float,
    furnished: bool,
    built_ins: bool,
) -> list[Box]:
    keep_clear = [LineString(f) for w in wdos for f in w.faces.values() if w.bottom_m < 0.8]
    keep_clear += [LineString(w.leaf) for w in wdos if w.leaf is not None]
    boxes: list[Box] = []
    for room in rooms:
        if room.label in ("closet", "hallway"):
            continue
        placed: list[Polygon] = []
        if built_ins and room.label in BUILT_INS:
            for width, depth, heights, colours, (lo, hi) in BUILT_INS[room.label]:
                wanted = int(rng.integers(lo, hi + 1))
                count = 0
                for _ in range(6 * wanted):
                    if count >= wanted:
                        break
                    corners = _against_wall(rng, room, width, depth, keep_clear, placed)
                    if corners is None:
                        continue
                    placed.append(Polygon(corners))
                    colour = colours[int(rng.integers(len(colours)))]
                    height = float(rng.uniform(*heights))
                    boxes.append(Box(room.index, corners, height, colour, built_in=True))
                    count += 1
            continue  # a room with built-ins gets no loose furniture
        if not furnished:
            continue
        kitchen = room.label == "kitchen"
        wanted = int(rng.integers(3, 7)) if kitchen else int(rng.integers(1, 5))
        for _ in range(4 * wanted):  # a few tries per box; many do not fit
            if len(placed) >= wanted:
                break
            corners = _against_wall(
                rng,
                room,
                (0.5, 3.0 if kitchen else 2.0),
                (0.55, 0.65) if kitchen else (0.4, 0.9),
                keep_clear,
                placed,
            )
            if corners is None:
                continue
            placed.append(Polygon(corners))
            if kitchen:  # counters: cabinet fronts in one of a few finishes
                height = 0.9
                colour = [(0.85, 0.85, 0.83), (0.55, 0.33, 0.15), (0.35, 0.36, 0.38)][
                    int(rng.integers(3))
                ]
            else:
                height = rng.uniform(0.4, min(1.0, camera_height - 0.2))
                colour = tuple(float(c) for c in rng.uniform(0.15, 0.7, 3))
            boxes.append(Box(room.index, corners, float(height), colour))
    return boxes


def _panos(
    rng: np.random.Generator,
    rooms: list[Room],
    wdos: list[Wdo],
    boxes: list[Box],
    per_room: tuple[int, int],
    doorway_share: float = 0.0,
) -> list[PanoSpec]:
    obstacles = [Polygon(b.corners).buffer(0.3) for b in boxes]
    obstacles += [LineString(w.leaf).buffer(0.3) for w in wdos if w.leaf is not None]
    specs: list[tuple[int, np.ndarray, int | None]] = []
    for room in rooms:
        narrow = _needs_doorway_camera(room)
        # (no draw when doorway_share is 0, so other homes stay as they were)
        if room.label == "closet" and (narrow or (doorway_share and rng.random() < doorway_share)):
            doorway = _doorway_camera(rng, room, rooms, wdos, boxes)
            if doorway is not None:
                specs.append((room.index, *doorway))
                continue
        if narrow:
            continue  # no pano: the caller draws another home
        area = room.shape.area
        lo, hi = per_room
        n = int(np.clip(round(area / 14.0) + int(rng.integers(0, 2)), lo, hi))
        free = room.shape.buffer(-PANO_WALL_CLEARANCE_M, join_style=2)
        for o in obstacles:
            free = free.difference(o)
        if free.is_empty:
            free = room.shape.buffer(-PANO_WALL_CLEARANCE_M, join_style=2)
        minx, miny, maxx, maxy = free.bounds
        chosen: list[np.ndarray] = []
        spacing = 1.2
        for _ in range(2000):
            if len(chosen) >= n:
                break
            p = np.array([rng.uniform(minx, maxx), rng.uniform(miny, maxy)])
            if not free.contains(Point(*p)):
                continue
            if any(np.linalg.norm(p - q) < spacing for q in chosen):
                spacing *= 0.98
                continue
            chosen.append(p)
        for p in chosen:
            specs.append((room.index, p, None))
    # capture order: room by room, as a photographer walks through the home
    out = []
    for k, (room, p, doorway) in enumerate(specs):
        yaw = rng.uniform(-math.pi, math.pi)
        stem = f"floor_01_partial_room_{room + 1:02d}_pano_{k + 1}"
        out.append(PanoSpec(stem, room, np.array([p[0], p[1], yaw]), doorway))
    return out


def _doorway_camera(
    rng: np.random.Generator, room: Room, rooms: list[Room], wdos: list[Wdo], boxes: list[Box]
) -> tuple[np.ndarray, int] | None:
    """(camera position, door index) for a pano of ``room`` taken from one of its doors: from
    0.1 m inside the door to 0.8 m beyond it, in the passage or the room outside, clear of
    walls and furniture. The door's own leaf, where it would stand within 0.6 m of the
    camera and fill half the view, is taken off. None where no door leaves room for a
    camera."""
    doors = [
        k
        for k, w in enumerate(wdos)
        if w.kind == "door" and not w.exterior and room.index in w.faces
    ]
    for k in rng.permutation(doors):
        door = wdos[int(k)]
        others = [LineString(w.leaf) for w in wdos if w.leaf is not None and w is not door]
        furniture = unary_union([Polygon(b.corners) for b in boxes] + others).buffer(0.3)
        a, b = door.faces[room.index]
        width = float(np.linalg.norm(b - a))
        along = (b - a) / width
        outward = np.array([along[1], -along[0]])
        centre = (a + b) / 2
        if room.shape.contains(Point(*(centre + 0.05 * outward))):
            outward = -outward
        clear = door_space(rooms, door).buffer(-0.15, join_style=2).difference(furniture)
        for _ in range(30):
            p = centre + outward * rng.uniform(-0.1, 0.8) + along * rng.uniform(-0.2, 0.2) * width
            if clear.contains(Point(*p)):
                if door.leaf is not None and LineString(door.leaf).distance(Point(*p)) < 0.6:
                    door.leaf, door.leaf_room = None, None
                return p, int(k)
    return None


def _groups(n: int, wdos: list[Wdo]) -> list[int]:
    parent = list(range(n))

    def find(k: int) -> int:
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return k

    for w in wdos:
        if w.kind == "opening" and len(w.rooms) == 2:
            parent[find(w.rooms[0])] = find(w.rooms[1])
    roots: dict[int, int] = {}
    return [roots.setdefault(find(k), len(roots)) for k in range(n)]


def generate_home(seed: int, options: GenOptions) -> Home:
    """A deterministic home for ``seed``; retried with derived seeds until it is well formed."""
    for attempt in range(50):
        rng = np.random.default_rng([seed, attempt])
        home = _try_home(rng, seed, options)
        if home is not None:
            return home
    raise RuntimeError(
        f"seed {seed}: could not generate a connected home with {options.rooms} rooms"
    )


def _try_home(rng: np.random.Generator, seed: int, options: GenOptions) -> Home | None:
    n_rooms = options.rooms
    n_merge = int(rng.binomial(n_rooms, 0.12)) if n_rooms >= 4 else 0
    n_cells = n_rooms + n_merge
    area = sum(rng.uniform(8.0, 16.0) for _ in range(n_cells))
    aspect = rng.uniform(1.0, 1.8)
    width = math.sqrt(area * aspect)
    depth = area / width
    footprint = Polygon([(0, 0), (width, 0), (width, depth), (0, depth)])
    cells = _split_cells(rng, footprint, n_cells, options.twin_share)
    if len(cells) < n_cells:
        return None
    # L and T shapes: merge neighbours that share only part of an edge
    for _ in range(n_merge):
        pairs = []
        for i in range(len(cells)):
            for j in range(i + 1, len(cells)):
                union = unary_union([cells[i], cells[j]])
                if union.geom_type == "Polygon" and len(clean_ring(union)) > 4:
                    if union.area < 45.0:
                        pairs.append((i, j, union))
        if not pairs:
            break
        i, j, union = pairs[int(rng.integers(len(pairs)))]
        cells = [c for k, c in enumerate(cells) if k not in (i, j)] + [union]
    if len(cells) != n_rooms:
        # merges failed: split again to reach the room count
        if len(cells) < n_rooms:
            cells = _split_cells(rng, unary_union(cells), n_rooms, options.twin_share)
        if len(cells) != n_rooms:
            return None
    if rng.random() < 0.3:
        _chamfer(rng, cells, footprint)
    labels = _labels(rng, cells)
    if options.corridors:
        cells, labels = _corridors(rng, cells, labels)
    if options.small_closet_share:
        cells, labels = _small_closets(rng, cells, labels, options.small_closet_share)
    if rng.random() < 0.35:
        choices = [
            k for k, lab in enumerate(labels) if lab in ("living room", "bedroom", "dining room")
        ]
        if choices:
            k = int(rng.choice(choices))
            cells[k] = _bay(rng, cells[k], unary_union(cells))
    cells = [Polygon(clean_ring(c)) for c in cells]
    footprint = unary_union(cells)
    if footprint.geom_type != "Polygon":
        return None

    thickness = float(rng.uniform(0.1, 0.2))
    base_ceiling = float(rng.uniform(2.4, 3.0))
    camera_height = float(rng.uniform(1.2, 1.7))
    rooms: list[Room] = []
    for k, (cell, label) in enumerate(zip(cells, labels, strict=True)):
        inset = cell.buffer(-thickness / 2, join_style=2, mitre_limit=10.0)
        # only a closet, photographed from its doorway, may be too narrow to stand a camera in
        narrow_ok = label == "closet" and options.small_closet_share > 0
        least = 0.4 if narrow_ok else MIN_CAMERA_ROOM_WIDTH_M
        if inset.geom_type != "Polygon" or _min_width(inset) < least:
            return None
        ceiling = base_ceiling
        if label == "garage":
            ceiling = float(rng.uniform(2.6, 3.0))
        elif rng.random() < 0.2:
            ceiling = float(np.clip(base_ceiling + rng.uniform(-0.25, 0.3), 2.4, 3.0))
        room = Room(k, label, clean_ring(inset), ceiling, _floor_material(rng, label), cell)
        if label in ("living room", "bedroom", "dining room") and rng.random() < 0.15:
            # a sloped ceiling, rising 0.4-1.0 m across the room
            edges = np.roll(room.polygon, -1, axis=0) - room.polygon
            longest = edges[int(np.argmax(np.linalg.norm(edges, axis=1)))]
            direction = np.array([-longest[1], longest[0]]) / np.linalg.norm(longest)
            direction *= rng.choice([-1.0, 1.0])
            extent = float(np.ptp(room.polygon @ direction))
            room.ceiling_slope = direction * rng.uniform(0.4, 1.0) / max(extent, 1.0)
        rooms.append(room)

    occupancy = _Occupancy()
    wdos = _connect(rng, rooms, thickness, occupancy, options.door_width_m)
    if not wdos and n_rooms > 1:
        return None
    front = _exterior_door(rng, rooms, footprint, thickness, occupancy)
    if front is not None:
        wdos.append(front)
    wdos += _windows(rng, rooms, footprint, thickness, occupancy)
    for w in wdos:
        if w.kind == "door" and not w.exterior:
            _door_leaf(rng, w, rooms)
    boxes = _boxes(rng, rooms, wdos, camera_height, options.furnished, options.built_ins)
    panos = _panos(rng, rooms, wdos, boxes, options.panos_per_room, options.doorway_share)
    if any(not any(p.room == r.index for p in panos) for r in rooms):
        return None
    return Home(
        seed, rooms, wdos, boxes, panos, camera_height, thickness, _groups(len(rooms), wdos)
    )
