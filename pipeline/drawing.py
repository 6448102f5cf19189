"""The floorplan drawing people read: ``floorplan.png``, ``floorplan.svg``, ``floorplan.pdf``
and ``floorplan.dxf`` (``docs/outputs.md``).

1. Every component is turned so that its dominant walls run along the axes
   (:func:`axis_align`); ``floorplan.geojson`` uses the same frame.
2. :func:`plan_sheet` lays the components out in rows on one sheet and describes the drawing
   as primitives in sheet units (a pixel of the PNG at scale 1, y down): walls as one thick
   band around the rooms (a wall two rooms share is drawn once), doors as gaps with their
   leaf and swing, windows as breaks holding a thin double line, openings as gaps, each room
   with its name, dimensions and area, titles, the total area and a scale bar.
3. Three renderers draw that one sheet (Pillow, SVG text, fpdf2), so the files agree; the
   DXF (ezdxf) is written in meters on named layers for CAD users.

The PNG's text is set in DejaVu Sans, shipped in ``pipeline/fonts`` (its licence beside it),
so every machine draws the same letters and measures them alike.
"""

from __future__ import annotations

import dataclasses
import functools
import io
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal
from xml.sax.saxutils import escape

import numpy as np
import shapely
from shapely.geometry import LineString, Point, Polygon
from shapely.geometry.base import BaseGeometry
from shapely.ops import polylabel

from pipeline import conventions as cv
from pipeline.geometry import polygonal, union, valid_polygonal
from pipeline.posegraph import PoseGraphResult
from pipeline.stitch import Floorplan, Room

FONT_DIR = Path(__file__).parent / "fonts"
FONT_REGULAR = FONT_DIR / "DejaVuSans.ttf"
FONT_BOLD = FONT_DIR / "DejaVuSans-Bold.ttf"
FONT_FAMILY_SVG = "DejaVu Sans, Verdana, Arial, sans-serif"

AreaUnits = Literal["m2", "ft2"]
FT_PER_M = 1 / 0.3048
FT2_PER_M2 = FT_PER_M**2

UNITS_PER_M = 50.0  # sheet units (PNG pixels at scale 1) per meter
WALL_M = 0.12  # drawn wall thickness outside each room
GAP_CLOSE_M = 0.15  # gaps between neighbouring rooms' walls up to twice this are filled
SIMPLIFY_M = 0.04  # outline simplification for the drawing only (the GeoJSON keeps it all)
WIDE_DOOR_M = 1.3  # wider doors are drawn as garage or sliding doors, without a swing
CUT_DEPTH_M = WALL_M + GAP_CLOSE_M + 0.05  # how far a door or window cuts across the wall band
MARGIN = 40.0
TITLE_SIZE = 15.0
ROW_GAP = 60.0
COLUMN_GAP = 60.0
MAX_ROW_UNITS = 1800.0

INK = "#262626"
WALL = "#303030"
ROOM_FILL = "#fbf8f1"
ROOM_LINE = "#8a8a8a"
SWING = "#6b6b6b"
PAPER = "#ffffff"


# ------------------------------------------------------------------ the axis-aligned frame


def wall_directions(shapes: list[BaseGeometry]) -> tuple[np.ndarray, np.ndarray]:
    """Direction (radians) and length of every boundary segment of the given polygons."""
    angles, lengths = [], []
    for shape in shapes:
        for polygon in getattr(shape, "geoms", [shape]):
            if not isinstance(polygon, Polygon) or polygon.is_empty:
                continue
            for ring in (polygon.exterior, *polygon.interiors):
                xy = np.asarray(ring.coords)
                step = np.diff(xy, axis=0)
                angles.append(np.arctan2(step[:, 1], step[:, 0]))
                lengths.append(np.hypot(step[:, 0], step[:, 1]))
    if not angles:
        return np.zeros(0), np.zeros(0)
    return np.concatenate(angles), np.concatenate(lengths)


def axis_rotation(shapes: list[BaseGeometry]) -> float:
    """The rotation (radians, |r| <= 45 deg) that turns the walls' length-weighted dominant
    direction onto the axes: walls vote with 4x their angle, so the four axis directions
    count as one."""
    angles, lengths = wall_directions(shapes)
    if not lengths.sum():
        return 0.0
    vote = np.sum(lengths * np.exp(4j * angles))
    if abs(vote) < 1e-9:
        return 0.0
    return float(-np.angle(vote) / 4)


def axis_deviation_deg(shapes: list[BaseGeometry]) -> float:
    """Length-weighted mean angle (degrees) between the walls and their nearest axis."""
    angles, lengths = wall_directions(shapes)
    if not lengths.sum():
        return 0.0
    deviation = np.abs((angles + np.pi / 4) % (np.pi / 2) - np.pi / 4)
    return float(np.rad2deg(np.sum(lengths * deviation) / lengths.sum()))


def _rotate(geometry: BaseGeometry, angle: float) -> BaseGeometry:
    c, s = np.cos(angle), np.sin(angle)
    turned = shapely.transform(geometry, lambda xy: xy @ np.array([[c, s], [-s, c]]))
    # rounding can make a sliver of a valid outline cross itself, which unions refuse
    return turned if turned.is_valid else valid_polygonal(turned)


def _landscape_turn(shapes: list[BaseGeometry]) -> float:
    """:func:`axis_rotation`, a quarter turn more where that makes the floor wider than tall
    (as plans are drawn, and as screens and pages are)."""
    turn = axis_rotation(shapes)
    if shapes:
        x0, y0, x1, y1 = shapely.total_bounds([_rotate(s, turn) for s in shapes])
        if y1 - y0 > 1.05 * (x1 - x0):
            turn += np.pi / 2
    return turn


def axis_align(poses: PoseGraphResult, floorplan: Floorplan) -> tuple[PoseGraphResult, Floorplan]:
    """Poses and floorplan with every component turned about its origin so its dominant
    walls run along x and y, wider than tall. Relative poses, areas and topology are
    unchanged."""
    turn = {
        component: _landscape_turn([r.shape for r in floorplan.rooms if r.component == component])
        for component in range(len(poses.components))
    }
    wTi = {
        pano_id: cv.compose(cv.pose(0.0, 0.0, turn[poses.component_of[pano_id]]), pose)
        for pano_id, pose in poses.wTi.items()
    }
    rooms = [
        dataclasses.replace(room, shape=_rotate(room.shape, turn[room.component]))
        for room in floorplan.rooms
    ]
    floors = {c: _rotate(floor, turn[c]) for c, floor in floorplan.floors.items()}
    return dataclasses.replace(poses, wTi=wTi), Floorplan(rooms, floors, dict(floorplan.room_of))


# ------------------------------------------------------------------ names, numbers


def room_names(floorplan: Floorplan, labels: dict[str, str]) -> dict[int, str]:
    """Each room's name: the label its panos carry most often (ZInD's ``label``), else
    "Room N"; a name that several rooms share is numbered ("Bedroom 1", "Bedroom 2")."""
    names: dict[int, str] = {}
    for index, room in enumerate(floorplan.rooms, start=1):
        found = [labels[p].strip() for p in room.panos if labels.get(p, "").strip()]
        if found:
            name = max(sorted(set(found)), key=found.count)
            names[room.room] = name[:1].upper() + name[1:]
        else:
            names[room.room] = f"Room {index}"
    for name in set(names.values()):
        holders = [room for room, held in names.items() if held == name]
        if len(holders) > 1 and not name.startswith("Room "):
            for number, room in enumerate(sorted(holders), start=1):
                names[room] = f"{name} {number}"
    return names


def format_area(area_m2: float, units: AreaUnits) -> str:
    if units == "ft2":
        return f"{area_m2 * FT2_PER_M2:,.0f} ft²"
    return f"{area_m2:,.1f} m²"


def format_length(length_m: float, units: AreaUnits) -> str:
    if units == "ft2":
        inches = round(length_m * FT_PER_M * 12)
        return f"{inches // 12}'{inches % 12}\""
    return f"{length_m:.1f}"


def format_dimensions(width_m: float, depth_m: float, units: AreaUnits) -> str:
    suffix = "" if units == "ft2" else " m"
    return f"{format_length(width_m, units)} × {format_length(depth_m, units)}{suffix}"


# ------------------------------------------------------------------ the sheet


@dataclass
class Shape:
    """A filled region (even-odd rule over its rings) with an optional outline."""

    rings: list[np.ndarray]
    fill: str | None
    stroke: str | None = None
    width: float = 1.0


@dataclass
class Line:
    points: np.ndarray  # (N, 2) open polyline
    colour: str
    width: float


@dataclass
class Text:
    x: float
    y: float  # baseline
    text: str
    size: float
    bold: bool = False
    anchor: Literal["start", "middle", "end"] = "middle"
    colour: str = INK


@dataclass
class Sheet:
    width: float
    height: float
    items: list[Shape | Line | Text] = field(default_factory=list)


@dataclass
class Opening:
    """A door, window or opening in the aligned frame: its two ends and the direction into
    the room of the pano that saw it."""

    kind: str
    ends: np.ndarray  # (2, 2) meters
    inward: np.ndarray  # unit normal pointing into that room
    component: int


def openings_from(wdos: list[dict], poses: PoseGraphResult) -> list[Opening]:
    """:class:`Opening` per placed W/D/O (``export.placed_wdos`` of the aligned poses)."""
    result = []
    for wdo in wdos:
        ends = np.asarray(wdo["ends"], dtype=float)
        direction = ends[1] - ends[0]
        length = float(np.hypot(*direction))
        if length < 1e-6:
            continue
        normal = np.array([-direction[1], direction[0]]) / length
        camera = poses.wTi[wdo["pano_id"]][:2]
        if np.dot(camera - ends.mean(axis=0), normal) < 0:
            normal = -normal
        result.append(Opening(wdo["kind"], ends, normal, wdo["component"]))
    return result


@functools.lru_cache(maxsize=32)
def _font(points: int, bold: bool):  # noqa: ANN202
    from PIL import ImageFont

    return ImageFont.truetype(str(FONT_BOLD if bold else FONT_REGULAR), points)


def _measure(text: str, size: float, bold: bool = False) -> float:
    """Width of ``text`` in sheet units at ``size``, by DejaVu Sans's metrics."""
    return _font(max(1, round(size * 4)), bold).getlength(text) / 4


def _rings(geometry: BaseGeometry) -> list[list[np.ndarray]]:
    """Per polygon (largest first), its exterior then its holes."""
    polygons = [g for g in getattr(geometry, "geoms", [geometry]) if isinstance(g, Polygon)]
    polygons = sorted((p for p in polygons if not p.is_empty), key=lambda p: -p.area)
    return [
        [np.asarray(p.exterior.coords), *(np.asarray(h.coords) for h in p.interiors)]
        for p in polygons
    ]


def drawn_room_shape(shape: BaseGeometry) -> BaseGeometry:
    """A room's outline as drawn: simplified by ``SIMPLIFY_M``, valid, areal."""
    return valid_polygonal(shape.simplify(SIMPLIFY_M))


def _cut(opening: Opening) -> Polygon:
    (a, b), n = opening.ends, opening.inward
    return Polygon(
        [a + n * CUT_DEPTH_M, b + n * CUT_DEPTH_M, b - n * CUT_DEPTH_M, a - n * CUT_DEPTH_M]
    )


def wall_band(shapes: list[BaseGeometry], openings: list[Opening]) -> BaseGeometry:
    """The walls as one region: every room grown by the wall thickness, gaps between
    neighbours closed, the rooms themselves and the door, window and opening cuts removed."""
    rooms = union(shapes)
    if rooms.is_empty:
        return Polygon()
    grown = rooms.buffer(WALL_M + GAP_CLOSE_M, join_style="mitre", mitre_limit=3.0)
    closed = grown.buffer(-GAP_CLOSE_M, join_style="mitre", mitre_limit=3.0)
    walls = closed.difference(rooms)
    if openings:
        walls = walls.difference(union([_cut(o) for o in openings]))
    return polygonal(walls)


def _label_point(shape: BaseGeometry) -> np.ndarray:
    largest = max(getattr(shape, "geoms", [shape]), key=lambda g: g.area)
    point = polylabel(largest, tolerance=0.05) if isinstance(largest, Polygon) else None
    if point is None or point.is_empty:
        point = largest.representative_point()
    return np.array([point.x, point.y])


def _chord_width(shape: BaseGeometry, at: np.ndarray) -> float:
    """Width (meters) of the room along the horizontal line through ``at``."""
    x0, _, x1, _ = shape.bounds
    chord = shape.intersection(LineString([(x0 - 1, at[1]), (x1 + 1, at[1])]))
    for piece in getattr(chord, "geoms", [chord]):
        if piece.distance(Point(at)) < 1e-6:
            return float(piece.length)
    return float(x1 - x0)


def _room_label(name: str, shape: BaseGeometry, units: AreaUnits, to_sheet) -> list[Text]:
    """Name, dimensions and area, as large as fits the room (down to a legible minimum;
    lines that do not fit are left out, the name last)."""
    at = _label_point(shape)
    x0, y0, x1, y1 = shape.bounds
    lines = [
        (name, True),
        (format_dimensions(x1 - x0, y1 - y0, units), False),
        (format_area(shape.area, units), False),
    ]
    room_width = _chord_width(shape, at) * UNITS_PER_M * 0.9
    room_height = (y1 - y0) * UNITS_PER_M * 0.8
    for count in (3, 2, 1):
        for size in (13.0, 11.0, 9.5, 8.0):
            block = lines[:count]
            wide = max(_measure(text, size, bold) for text, bold in block)
            if wide <= room_width and count * size * 1.25 <= room_height:
                break
        else:
            continue
        break
    else:
        block, size = lines[:1], 8.0
    cx, cy = to_sheet(at[None])[0]
    top = cy - (len(block) * size * 1.25) / 2 + size
    return [
        Text(cx, top + i * size * 1.25, text, size, bold) for i, (text, bold) in enumerate(block)
    ]


def _door_symbol(opening: Opening, to_sheet) -> list[Line]:
    """The leaf open at 90 degrees into the room, hinged at the first end, and its swing; a
    door wider than ``WIDE_DOOR_M`` (a garage or sliding door) as a line in the wall."""
    (hinge, latch), n = opening.ends, opening.inward
    width = float(np.hypot(*(latch - hinge)))
    if width > WIDE_DOOR_M:
        middle = -n * WALL_M / 2
        return [Line(to_sheet(np.stack([hinge + middle, latch + middle])), INK, 1.6)]
    leaf_end = hinge + n * width
    start = np.arctan2(*(latch - hinge)[::-1])
    stop = np.arctan2(n[1], n[0])
    sweep = cv.wrap_angle(stop - start)
    arc = hinge + width * np.stack(
        [np.cos(start + np.linspace(0, sweep, 16)), np.sin(start + np.linspace(0, sweep, 16))],
        axis=1,
    )
    return [
        Line(to_sheet(np.stack([hinge, leaf_end])), INK, 1.6),
        Line(to_sheet(arc), SWING, 0.8),
    ]


def _window_symbol(opening: Opening, to_sheet) -> list[Shape | Line]:
    """A break in the wall holding a thin double line (the glazing)."""
    (a, b), n = opening.ends, -opening.inward  # outward: the wall lies outside the room
    frame = to_sheet(np.stack([a, b, b + n * WALL_M, a + n * WALL_M, a]))
    middle = to_sheet(np.stack([a + n * WALL_M / 2, b + n * WALL_M / 2]))
    return [Shape([frame], PAPER, INK, 0.9), Line(middle, INK, 0.9)]


def _scale_bar(x: float, y: float, units: AreaUnits) -> list[Shape | Text]:
    """A bar of 5 m (or 15 ft) in alternating segments, labelled at its ends."""
    if units == "ft2":
        step_m, steps, unit = 5 / FT_PER_M, 3, "ft"
    else:
        step_m, steps, unit = 1.0, 5, "m"
    items: list[Shape | Text] = []
    step = step_m * UNITS_PER_M
    for k in range(steps):
        ring = np.array([[x + k * step, y], [x + (k + 1) * step, y],
                         [x + (k + 1) * step, y + 6], [x + k * step, y + 6]])  # fmt: skip
        items.append(Shape([ring], INK if k % 2 == 0 else PAPER, INK, 0.8))
    label = 5 * steps if unit == "ft" else steps
    items.append(Text(x, y + 20, "0", 9.0, anchor="middle"))
    items.append(Text(x + steps * step, y + 20, f"{label:g} {unit}", 9.0, anchor="middle"))
    return items


@dataclass
class _Part:
    """One component on the sheet: its rooms as drawn, walls, openings and title."""

    rooms: list[Room]
    shapes: dict[int, BaseGeometry]  # room -> drawn shape
    openings: list[Opening]
    walls: BaseGeometry
    origin: tuple[float, float]  # meters: the top-left corner of its extent
    title: str
    width: float  # sheet units, title included
    height: float


def plan_sheet(
    poses: PoseGraphResult,
    floorplan: Floorplan,
    openings: list[Opening],
    names: dict[int, str],
    units: AreaUnits = "m2",
) -> Sheet:
    """The drawing of an axis-aligned floorplan (:func:`axis_align`) as sheet primitives."""
    parts = []
    for component in range(len(poses.components)):
        rooms = [r for r in floorplan.rooms if r.component == component]
        shapes = {r.room: drawn_room_shape(r.shape) for r in rooms}
        shapes = {k: s for k, s in shapes.items() if not s.is_empty}
        own = [o for o in openings if o.component == component]
        walls = wall_band(list(shapes.values()), own)
        extent = union([walls, *shapes.values()])
        if extent.is_empty:
            continue
        area = sum(r.area_m2 for r in rooms)
        title = ""  # one part: the sheet's heading says it all
        if len(poses.components) > 1:
            rooms_text = f"{len(rooms)} room{'s' * (len(rooms) != 1)}"
            title = f"Part {component + 1} · {rooms_text} · {format_area(area, units)}"
        x0, y0, x1, y1 = extent.bounds
        width = max((x1 - x0) * UNITS_PER_M, _measure(title, TITLE_SIZE, True))
        height = (y1 - y0) * UNITS_PER_M + TITLE_SIZE * 2
        parts.append(_Part(rooms, shapes, own, walls, (x0, y1), title, width, height))

    # rows, left to right, each as wide as the widest part or MAX_ROW_UNITS
    row_limit = max([MAX_ROW_UNITS] + [p.width for p in parts])
    header = 64.0
    placed, x, y, row_height, sheet_width = [], MARGIN, MARGIN + header, 0.0, 0.0
    for part in parts:
        if x > MARGIN and x + part.width > MARGIN + row_limit:
            x, y, row_height = MARGIN, y + row_height + ROW_GAP, 0.0
        placed.append((part, x, y))
        x += part.width + COLUMN_GAP
        row_height = max(row_height, part.height)
        sheet_width = max(sheet_width, x - COLUMN_GAP + MARGIN)
    total = sum(r.area_m2 for r in floorplan.rooms)
    heading = f"Floor plan · {len(floorplan.rooms)} rooms · total {format_area(total, units)}"
    other = format_area(total, "ft2" if units == "m2" else "m2")
    sub = f"{other} · {len(poses.components)} part{'s' * (len(poses.components) != 1)}"
    sheet_width = max(sheet_width, MARGIN * 2 + _measure(heading, 20.0, True), 420.0)
    sheet = Sheet(sheet_width, y + row_height + 80.0)
    sheet.items.append(Text(MARGIN, MARGIN + 16, heading, 20.0, True, "start"))
    sheet.items.append(Text(MARGIN, MARGIN + 40, sub, 11.0, False, "start", SWING))

    for part, left, top in placed:
        ox, oy = part.origin

        def to_sheet(points, left=left, top=top, ox=ox, oy=oy) -> np.ndarray:
            points = np.asarray(points, dtype=float).reshape(-1, 2)
            return np.stack(
                [left + (points[:, 0] - ox) * UNITS_PER_M,
                 top + TITLE_SIZE * 2 + (oy - points[:, 1]) * UNITS_PER_M], axis=1
            )  # fmt: skip

        if part.title:
            sheet.items.append(Text(left, top + TITLE_SIZE, part.title, TITLE_SIZE, True, "start"))
        for shape in part.shapes.values():
            for rings in _rings(shape):
                sheet.items.append(Shape([to_sheet(r) for r in rings], ROOM_FILL, ROOM_LINE, 0.8))
        for rings in _rings(part.walls):
            sheet.items.append(Shape([to_sheet(r) for r in rings], WALL))
        for opening in part.openings:
            if opening.kind == "door":
                sheet.items.extend(_door_symbol(opening, to_sheet))
            elif opening.kind == "window":
                sheet.items.extend(_window_symbol(opening, to_sheet))
        for room in part.rooms:
            if room.room in part.shapes:
                label = _room_label(names[room.room], part.shapes[room.room], units, to_sheet)
                sheet.items.extend(label)
    sheet.items.extend(_scale_bar(MARGIN, sheet.height - 56.0, units))
    return sheet


# ------------------------------------------------------------------ renderers


def _rgb(colour: str) -> tuple[int, int, int]:
    return tuple(int(colour[i : i + 2], 16) for i in (1, 3, 5))  # type: ignore[return-value]


def render_png(sheet: Sheet, max_width_px: int = 3200) -> bytes:
    """The sheet as a PNG, drawn at twice its size and halved, for smooth edges."""
    from PIL import Image, ImageDraw

    scale = min(1.5, max_width_px / sheet.width)
    factor = 2 * scale
    size = (max(1, round(sheet.width * factor)), max(1, round(sheet.height * factor)))
    image = Image.new("RGB", size, PAPER)
    draw = ImageDraw.Draw(image)
    for item in sheet.items:
        if isinstance(item, Shape):
            flat = [[tuple(p) for p in ring * factor] for ring in item.rings]
            if item.fill is not None and len(flat) == 1:
                draw.polygon(flat[0], fill=_rgb(item.fill))
            elif item.fill is not None:  # holes: a mask over the shape's own box
                left, top = np.floor(item.rings[0].min(axis=0) * factor).astype(int) - 1
                right, bottom = np.ceil(item.rings[0].max(axis=0) * factor).astype(int) + 1
                mask = Image.new("L", (int(right - left), int(bottom - top)), 0)
                mask_draw = ImageDraw.Draw(mask)
                for index, ring in enumerate(flat):
                    mask_draw.polygon(
                        [(x - left, y - top) for x, y in ring], fill=0 if index else 255
                    )
                image.paste(_rgb(item.fill), (int(left), int(top), int(right), int(bottom)), mask)
            if item.stroke is not None:
                for ring in flat:
                    draw.line(
                        ring,
                        fill=_rgb(item.stroke),
                        width=max(1, round(item.width * factor)),
                        joint="curve",
                    )
        elif isinstance(item, Line):
            points = [tuple(p) for p in item.points * factor]
            draw.line(
                points,
                fill=_rgb(item.colour),
                width=max(1, round(item.width * factor)),
                joint="curve",
            )
        else:
            font = _font(round(item.size * factor), item.bold)
            anchor = {"start": "ls", "middle": "ms", "end": "rs"}[item.anchor]
            draw.text((item.x * factor, item.y * factor), item.text, font=font,
                      fill=_rgb(item.colour), anchor=anchor)  # fmt: skip
    image = image.reduce(2)  # 2 x 2 box filter: the smooth edges, at a fraction of a resize
    buffer = io.BytesIO()
    image.save(buffer, format="PNG", compress_level=3)
    return buffer.getvalue()


def _path(rings: list[np.ndarray]) -> str:
    return " ".join("M " + " L ".join(f"{x:.2f} {y:.2f}" for x, y in ring) + " Z" for ring in rings)


def render_svg(sheet: Sheet) -> bytes:
    """The sheet as a standalone SVG 1.1 document."""
    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<svg xmlns="http://www.w3.org/2000/svg" version="1.1" width="{sheet.width:.0f}" '
        f'height="{sheet.height:.0f}" viewBox="0 0 {sheet.width:.2f} {sheet.height:.2f}">',
        f'<rect width="100%" height="100%" fill="{PAPER}"/>',
        f'<g font-family="{FONT_FAMILY_SVG}" stroke-linejoin="round" stroke-linecap="round">',
    ]
    for item in sheet.items:
        if isinstance(item, Shape):
            fill = item.fill or "none"
            stroke = (
                f' stroke="{item.stroke}" stroke-width="{item.width:.2f}"' if item.stroke else ""
            )
            out.append(f'<path d="{_path(item.rings)}" fill="{fill}" fill-rule="evenodd"{stroke}/>')
        elif isinstance(item, Line):
            points = " ".join(f"{x:.2f},{y:.2f}" for x, y in item.points)
            out.append(
                f'<polyline points="{points}" fill="none" stroke="{item.colour}" '
                f'stroke-width="{item.width:.2f}"/>'
            )
        else:
            weight = ' font-weight="bold"' if item.bold else ""
            out.append(
                f'<text x="{item.x:.2f}" y="{item.y:.2f}" font-size="{item.size:.2f}" '
                f'text-anchor="{item.anchor}" fill="{item.colour}"{weight}>{escape(item.text)}</text>'
            )
    out += ["</g>", "</svg>", ""]
    return "\n".join(out).encode()


PDF_POINTS_PER_UNIT = 0.6


def render_pdf(sheet: Sheet) -> bytes:
    """The sheet as a one-page vector PDF (fpdf2), the page as large as the sheet. Its text
    is in the PDF's built-in Helvetica (nothing to embed; narrower than DejaVu Sans, by
    which the labels were fitted)."""
    from fpdf import FPDF
    from fpdf.drawing import IntersectionRule, PathPaintRule

    k = PDF_POINTS_PER_UNIT
    pdf = FPDF(unit="pt", format=(sheet.width * k, sheet.height * k))
    pdf.set_auto_page_break(False)
    pdf.set_margin(0)
    pdf.set_creator("panoplan")
    pdf.add_page()
    for item in sheet.items:
        if isinstance(item, Shape | Line):
            rings = item.rings if isinstance(item, Shape) else [item.points]
            with pdf.new_path() as path:
                path.style.intersection_rule = IntersectionRule.EVENODD
                path.style.stroke_join_style = "round"
                path.style.stroke_cap_style = "round"
                if isinstance(item, Shape):
                    path.style.fill_color = item.fill or PAPER
                    path.style.stroke_color = item.stroke or PAPER
                    path.style.stroke_width = item.width * k
                    path.style.paint_rule = (
                        PathPaintRule.STROKE_FILL_EVENODD
                        if item.fill and item.stroke
                        else PathPaintRule.FILL_EVENODD
                        if item.fill
                        else PathPaintRule.STROKE
                    )
                else:
                    path.style.stroke_color = item.colour
                    path.style.stroke_width = item.width * k
                    path.style.paint_rule = PathPaintRule.STROKE
                for ring in rings:
                    path.move_to(*(ring[0] * k))
                    for point in ring[1:]:
                        path.line_to(*(point * k))
                    if isinstance(item, Shape):
                        path.close()
        else:
            pdf.set_font("Helvetica", "B" if item.bold else "", item.size * k)
            pdf.set_text_color(*_rgb(item.colour))
            width = pdf.get_string_width(item.text)
            shift = {"start": 0.0, "middle": width / 2, "end": width}[item.anchor]
            pdf.text(item.x * k - shift, item.y * k, item.text)
    return bytes(pdf.output())


# ------------------------------------------------------------------ DXF


DXF_LAYERS = {
    "ROOMS": 8,  # AutoCAD colour index: grey
    "WALLS": 7,
    "DOORS": 1,
    "WINDOWS": 5,
    "OPENINGS": 3,
    "LABELS": 7,
}
DXF_APP = "PANOPLAN"


def floorplan_dxf(
    poses: PoseGraphResult,
    floorplan: Floorplan,
    openings: list[Opening],
    names: dict[int, str],
    units: AreaUnits = "m2",
) -> bytes:
    """Walls, rooms, doors, windows, openings and room labels in meters on named layers.

    Rooms are the exact polygons of ``floorplan.geojson``, one closed polyline per ring,
    tagged with XDATA (``PANOPLAN``: room, component, 0 for the outline or 1 for a hole);
    parts of the floor are placed side by side, 2 m apart, as in the drawing."""
    import ezdxf
    from ezdxf import units as dxf_units

    doc = ezdxf.new("R2010", setup=True)
    doc.units = dxf_units.M
    doc.appids.add(DXF_APP)
    for name, colour in DXF_LAYERS.items():
        doc.layers.add(name, color=colour)
    msp = doc.modelspace()
    offset_x = 0.0
    for component in range(len(poses.components)):
        rooms = [r for r in floorplan.rooms if r.component == component]
        own = [o for o in openings if o.component == component]
        if not rooms:
            continue
        x0, _, x1, _ = shapely.total_bounds([r.shape for r in rooms])
        shift = np.array([offset_x - x0, 0.0])
        offset_x += (x1 - x0) + 2.0 + 2 * WALL_M
        drawn_shapes = [drawn_room_shape(r.shape) for r in rooms]
        for room, drawn in zip(rooms, drawn_shapes, strict=True):
            for rings in _rings(room.shape):
                for index, ring in enumerate(rings):
                    line = msp.add_lwpolyline(
                        ring[:-1] + shift, close=True, dxfattribs={"layer": "ROOMS"}
                    )
                    line.set_xdata(
                        DXF_APP, [(1070, room.room), (1070, component), (1070, int(index > 0))]
                    )
            if drawn.is_empty:
                continue
            at = _label_point(drawn) + shift
            x0r, y0r, x1r, y1r = drawn.bounds
            text = "\\P".join([names[room.room], format_dimensions(x1r - x0r, y1r - y0r, units),
                               format_area(room.area_m2, units)])  # fmt: skip
            msp.add_mtext(text, dxfattribs={"layer": "LABELS", "char_height": 0.18}).set_location(
                tuple(at), attachment_point=5
            )
        walls = wall_band(drawn_shapes, own)
        for rings in _rings(walls):
            hatch = msp.add_hatch(color=7, dxfattribs={"layer": "WALLS"})
            for index, ring in enumerate(rings):
                msp.add_lwpolyline(ring[:-1] + shift, close=True, dxfattribs={"layer": "WALLS"})
                hatch.paths.add_polyline_path(ring[:-1] + shift, is_closed=True,
                                              flags=1 if index == 0 else 0)  # fmt: skip
        for opening in own:
            layer = {"door": "DOORS", "window": "WINDOWS", "opening": "OPENINGS"}[opening.kind]
            a, b = opening.ends + shift
            msp.add_line(tuple(a), tuple(b), dxfattribs={"layer": layer})
            width = float(np.hypot(*(b - a)))
            if opening.kind == "door" and width <= WIDE_DOOR_M:
                leaf = a + opening.inward * width
                msp.add_line(tuple(a), tuple(leaf), dxfattribs={"layer": layer})
                start = np.rad2deg(np.arctan2(*(b - a)[::-1]))
                stop = np.rad2deg(np.arctan2(opening.inward[1], opening.inward[0]))
                if cv.wrap_angle(np.deg2rad(stop - start)) < 0:
                    start, stop = stop, start
                msp.add_arc(tuple(a), width, start, stop, dxfattribs={"layer": layer})
    stream = io.StringIO()
    doc.write(stream)
    return stream.getvalue().encode()
