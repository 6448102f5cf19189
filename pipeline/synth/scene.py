"""A home as a 2.5D scene for the ray caster: vertical segments and the regions between them.

Every vertical surface is a segment with one blocked height interval
``[z_lo, z_hi]`` (walls block everything; the line of a door or opening on a room's
wall face blocks only above the door top, i.e. the lintel; a door leaf or a
furniture side blocks only below its top). Every segment knows the region on its
left and on its right (a room, the short passage through a wall at a door, the top
of a box, or -1 for solid wall), so a ray that passes a segment knows where it is
now and which floor and ceiling heights apply.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from shapely.geometry import Point

from pipeline.synth.home import Home

# segment materials
WALL, LINTEL, JAMB, LEAF, BOX, WINDOW = range(6)
# region kinds
ROOM, PASSAGE, BOXTOP = range(3)

#: Solid segments are lengthened by this much at both ends so that a ray through the
#: shared end point of two segments never slips between them.
END_OVERLAP_M = 2e-6
CASING_M = 0.07


@dataclass
class Scene:
    a: np.ndarray  # (S, 2) segment starts
    b: np.ndarray  # (S, 2) segment ends
    z_lo: np.ndarray  # (S,) blocked height interval
    z_hi: np.ndarray
    left: np.ndarray  # (S,) region on the left of a -> b, -1 for solid
    right: np.ndarray
    material: np.ndarray  # (S,) WALL, LINTEL, ...
    room: np.ndarray  # (S,) room whose paint the segment wears
    trim_z: np.ndarray  # (S,) below this height the segment shows trim colour
    win_lo: np.ndarray  # (S,) window (or exterior door) height interval, nan when none
    win_hi: np.ndarray
    colour: np.ndarray  # (S, 3) own colour of leaves and boxes
    reg_floor: np.ndarray  # (G,) floor height of each region
    reg_ceil: np.ndarray  # (G,) ceiling height at the world origin ...
    reg_ceil_grad: np.ndarray  # (G, 2) ... and its gradient (sloped ceilings)
    reg_room: np.ndarray
    reg_kind: np.ndarray
    reg_colour: np.ndarray  # (G, 3) box tops

    @property
    def full(self) -> np.ndarray:
        return np.isneginf(self.z_lo) & np.isposinf(self.z_hi)


class _Builder:
    def __init__(self) -> None:
        self.rows: list[tuple] = []
        self.regions: list[tuple] = []

    def region(
        self, floor: float, ceil: float, room: int, kind: int, colour=(0, 0, 0), grad=(0.0, 0.0)
    ) -> int:
        self.regions.append((floor, ceil, room, kind, colour, tuple(grad)))
        return len(self.regions) - 1

    def segment(
        self,
        a,
        b,
        z_lo=-np.inf,
        z_hi=np.inf,
        left=-1,
        right=-1,
        material=WALL,
        room=0,
        trim_z=0.0,
        win=(np.nan, np.nan),
        colour=(0, 0, 0),
    ) -> None:
        a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
        if np.isneginf(z_lo) and np.isposinf(z_hi):
            d = (b - a) / max(np.linalg.norm(b - a), 1e-12)
            a, b = a - d * END_OVERLAP_M, b + d * END_OVERLAP_M
        self.rows.append((a, b, z_lo, z_hi, left, right, material, room, trim_z, win, colour))

    def build(self) -> Scene:
        cols = list(zip(*self.rows, strict=True))
        regs = list(zip(*self.regions, strict=True))
        return Scene(
            a=np.array(cols[0]),
            b=np.array(cols[1]),
            z_lo=np.array(cols[2], dtype=np.float64),
            z_hi=np.array(cols[3], dtype=np.float64),
            left=np.array(cols[4], dtype=np.int64),
            right=np.array(cols[5], dtype=np.int64),
            material=np.array(cols[6], dtype=np.int64),
            room=np.array(cols[7], dtype=np.int64),
            trim_z=np.array(cols[8], dtype=np.float64),
            win_lo=np.array([w[0] for w in cols[9]], dtype=np.float64),
            win_hi=np.array([w[1] for w in cols[9]], dtype=np.float64),
            colour=np.array(cols[10], dtype=np.float64),
            reg_floor=np.array(regs[0], dtype=np.float64),
            reg_ceil=np.array(regs[1], dtype=np.float64),
            reg_ceil_grad=np.array(regs[5], dtype=np.float64).reshape(-1, 2),
            reg_room=np.array(regs[2], dtype=np.int64),
            reg_kind=np.array(regs[3], dtype=np.int64),
            reg_colour=np.array(regs[4], dtype=np.float64),
        )


def camera_region(home: Home, pano: int) -> int:
    """The region a pano's camera stands in: its room, or for a capture from a doorway, the
    door's passage or the room beyond it (numbered as ``build_scene`` numbers them)."""
    spec = home.panos[pano]
    if spec.doorway is None:
        return spec.room
    camera = Point(*spec.wTi[:2])
    door = home.wdos[spec.doorway]
    for k in door.rooms:
        if home.rooms[k].shape.contains(camera):
            return k
    passages = [k for k, w in enumerate(home.wdos) if not w.exterior]
    return len(home.rooms) + passages.index(spec.doorway)


def build_scene(home: Home, baseboard_m: np.ndarray, leaf_colour: tuple) -> Scene:
    """Segments and regions of a home. Region k < len(rooms) is room k, then one region per
    interior door or opening (its passage), in the order of ``home.wdos``."""
    sb = _Builder()
    for room in home.rooms:
        z0, gradient = room.ceiling_plane
        sb.region(0.0, z0, room.index, ROOM, grad=gradient)
    passage_of: dict[int, int] = {}
    for k, w in enumerate(home.wdos):
        if not w.exterior:
            passage_of[k] = sb.region(0.0, w.top_m, w.rooms[0], PASSAGE)

    for room in home.rooms:
        ring = room.polygon
        n = len(ring)
        base = float(baseboard_m[room.index])
        for e in range(n):
            p, q = ring[e], ring[(e + 1) % n]
            length = float(np.linalg.norm(q - p))
            d = (q - p) / length
            normal = np.array([-d[1], d[0]])
            # W/D/O faces on this edge, as intervals of the edge parameter (meters)
            pieces = []
            for k, w in enumerate(home.wdos):
                face = w.faces.get(room.index)
                if face is None:
                    continue
                off = (face - p) @ normal
                if np.max(np.abs(off)) > 1e-6:
                    continue
                s = np.sort((face - p) @ d)
                if s[0] < -1e-6 or s[1] > length + 1e-6:
                    continue
                pieces.append((float(s[0]), float(s[1]), k))
            pieces.sort()
            cursor = 0.0
            for s0, s1, k in pieces + [(length, length, -1)]:
                casing = k >= 0 and home.wdos[k].kind == "door"
                top = home.wdos[k].top_m if k >= 0 else 0.0
                wall_end = s0
                if casing:
                    wall_end = max(s0 - CASING_M, cursor)
                if wall_end > cursor + 1e-9:
                    sb.segment(
                        p + d * cursor,
                        p + d * wall_end,
                        left=room.index,
                        room=room.index,
                        trim_z=base,
                    )
                if wall_end < s0:
                    sb.segment(
                        p + d * wall_end,
                        p + d * s0,
                        left=room.index,
                        room=room.index,
                        trim_z=top + CASING_M,
                    )
                if k < 0:
                    break
                w = home.wdos[k]
                a, b = p + d * s0, p + d * s1
                if w.exterior:
                    sb.segment(
                        a,
                        b,
                        left=room.index,
                        material=WINDOW,
                        room=room.index,
                        trim_z=base if w.kind == "window" else -1.0,
                        win=(w.bottom_m, w.top_m),
                    )
                else:
                    sb.segment(
                        a,
                        b,
                        z_lo=w.top_m,
                        left=room.index,
                        right=passage_of[k],
                        material=LINTEL,
                        room=room.index,
                        trim_z=w.top_m + CASING_M if w.kind == "door" else w.top_m,
                    )
                cursor = s1
                # casing after a door
                if casing:
                    nxt = next(
                        (pc[0] for pc in pieces if pc[0] >= s1 - 1e-9 and pc[2] != k), length
                    )
                    end = min(s1 + CASING_M, nxt)
                    if end > s1 + 1e-9:
                        sb.segment(
                            p + d * s1,
                            p + d * end,
                            left=room.index,
                            room=room.index,
                            trim_z=top + CASING_M,
                        )
                        cursor = end

    for w in home.wdos:
        if w.exterior:
            continue
        fi, fj = w.faces[w.rooms[0]], w.faces[w.rooms[1]]
        for end in range(2):
            sb.segment(fi[end], fj[end], material=JAMB, room=w.rooms[0], trim_z=np.inf)
        if w.leaf is not None:
            r = int(w.leaf_room)
            sb.segment(
                w.leaf[0],
                w.leaf[1],
                z_hi=w.top_m - 0.01,
                left=r,
                right=r,
                material=LEAF,
                room=r,
                colour=leaf_colour,
            )

    for box in home.boxes:
        room = home.rooms[box.room]
        z0, gradient = room.ceiling_plane
        top = sb.region(box.height_m, z0, box.room, BOXTOP, box.colour, grad=gradient)
        for e in range(4):
            sb.segment(
                box.corners[e],
                box.corners[(e + 1) % 4],
                z_hi=box.height_m,
                left=top,
                right=box.room,
                material=BOX,
                room=box.room,
                colour=box.colour,
            )
    return sb.build()
