"""Stage "layout": a pano's room layout (ZInD annotation or HorizonNet prediction) -> room shape.

The result is a :class:`RoomLayout`: the floor-wall boundary as a polygon in the
pano's own frame (meters, camera at the origin), a confidence per contour point,
and the windows, doors and openings as wall segments on it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import Point, Polygon

from pipeline import conventions as cv
from pipeline.data import WDO, RoomLayout, TourError
from pipeline.validate import InputError, finite, load_layout_json, number

#: Metric 1-sigma of a boundary point's depth at which its confidence is 1/2.
CONFIDENCE_SIGMA_M = 0.10


def boundary_confidence(
    distance_m: np.ndarray, camera_height_m: float, sigma_rad: np.ndarray
) -> np.ndarray:
    """Confidence of floor-boundary points from their angular uncertainty.

    The metric depth error of a floor point grows as d(distance)/d(angle) =
    h / sin^2(depression): far points are much less certain than near ones.
    """
    depression = np.arctan2(camera_height_m, np.maximum(distance_m, 1e-3))
    sigma_m = sigma_rad * camera_height_m / np.sin(depression) ** 2
    return 1.0 / (1.0 + sigma_m / CONFIDENCE_SIGMA_M)


def sample_contour(
    polygon: np.ndarray, count: int, values: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray | None]:
    """``count`` points evenly spaced along a closed contour, and per-vertex ``values``
    (e.g. confidence) interpolated to them."""
    closed = np.vstack([polygon, polygon[:1]])
    position = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(closed, axis=0).T))])
    targets = np.linspace(0.0, position[-1], count, endpoint=False)
    points = np.column_stack([np.interp(targets, position, closed[:, k]) for k in (0, 1)])
    if values is None:
        return points, None
    return points, np.interp(targets, position, np.append(values, values[:1]))


def _clean_polygon(points: np.ndarray, source: str) -> np.ndarray:
    """Drop repeated vertices (ZInD annotations repeat some) and check the rest."""
    keep = np.ones(len(points), dtype=bool)
    diffs = np.linalg.norm(points - np.roll(points, 1, axis=0), axis=1)
    keep &= diffs > 1e-6
    cleaned = points[keep] if keep.any() else points[:1]
    if len(cleaned) < 3:
        raise TourError(
            f"{source}: a room layout needs at least 3 distinct vertices, got {len(cleaned)}"
        )
    _near(cleaned, source, "a vertex")
    return cleaned


#: no wall of a room's layout lies farther than this from its camera
MAX_LAYOUT_DISTANCE_M = 500.0


def _near(points: np.ndarray, source: str, what: str) -> None:
    farthest = float(np.hypot(points[..., 0], points[..., 1]).max(initial=0.0))
    if farthest > MAX_LAYOUT_DISTANCE_M:
        raise InputError(
            f"{source}: {what} lies {farthest:.3g} m from the camera; a room's layout lies "
            f"within {MAX_LAYOUT_DISTANCE_M:g} m (check the coordinates and the scale)",
            "invalid_layout",
        )


def _orient_wdo(kind: str, a: np.ndarray, b: np.ndarray, room: Polygon | None, **heights) -> WDO:
    """Order the two ends so that the room interior lies on the left of start -> end."""
    direction = b - a
    left = np.array([-direction[1], direction[0]]) / max(np.linalg.norm(direction), 1e-9)
    centre = 0.5 * (a + b)
    if room is not None and room.is_valid:
        probe = 0.05
        if room.contains(Point(*(centre + probe * left))):
            return WDO(kind, a, b, **heights)
        if room.contains(Point(*(centre - probe * left))):
            return WDO(kind, b, a, **heights)
    # Fall back on the camera: it stands inside the room.
    if np.cross(direction, -a) > 0:
        return WDO(kind, a, b, **heights)
    return WDO(kind, b, a, **heights)


def room_layout_from_zind(
    record: dict, pano_id: str, layout_key: str, unit_m: float, path: Path
) -> RoomLayout:
    where = f"{path}: pano {pano_id}: {layout_key}"
    try:
        layout = record[layout_key]
        vertices = np.asarray(layout["vertices"], dtype=np.float64).reshape(-1, 2)
    except (KeyError, TypeError, ValueError, OverflowError):
        raise TourError(f"{where}: missing or malformed 'vertices' (a list of [x, y])") from None
    finite(vertices, where, "vertices")
    polygon = _clean_polygon(cv.zind_local_to_pano(vertices, unit_m), where)
    room = Polygon(polygon)
    if not room.is_valid:
        reason = shapely.is_valid_reason(room)
        # A ring that touches itself at a vertex is an annotation habit; edges that cross
        # leave no inside to speak of.
        if reason.startswith("Self-intersection"):
            x, y = (float(v) for v in reason[reason.find("[") + 1 : -1].split())
            raise InputError(
                f"{where}: the room's edges cross each other at ({x:.2f}, {y:.2f}) m in the pano's "
                "frame; a layout must be a simple polygon",
                "invalid_layout",
            )
        room = room.buffer(0)
    wdos: list[WDO] = []
    for kind, key in (("door", "doors"), ("window", "windows"), ("opening", "openings")):
        flat = layout.get(key, [])
        try:
            triples = finite(
                np.asarray(flat, dtype=np.float64).reshape(-1, 3, 2), where, f"'{key}'"
            )
        except InputError:
            raise
        except (TypeError, ValueError, OverflowError):
            raise TourError(
                f"{where}: '{key}' must hold 3 points per object (two ends and [bottom, top])"
            ) from None
        for ends_and_heights in triples:
            a, b = cv.zind_local_to_pano(ends_and_heights[:2], unit_m)
            _near(np.array([a, b]), where, f"an end of one of its '{key}'")
            if np.linalg.norm(b - a) < 1e-3:  # a repeated vertex: no width, nothing to align
                continue
            bottom, top = ends_and_heights[2]
            wdos.append(
                _orient_wdo(
                    kind, a, b, room, bottom_m=(bottom + 1.0) * unit_m, top_m=(top + 1.0) * unit_m
                )
            )
    distance = np.hypot(polygon[:, 0], polygon[:, 1])
    # Annotations: take one pixel of a 1024-wide pano as the angular uncertainty.
    confidence = boundary_confidence(distance, unit_m, np.full(len(polygon), np.pi / 512))
    ceiling = unit_m * number(
        record.get("ceiling_height", cv.DEFAULT_CEILING_HEIGHT_M / unit_m),
        f"{path}: pano {pano_id}",
        "ceiling_height",
    )
    return RoomLayout(pano_id, polygon, confidence, wdos, unit_m, ceiling, "gt")


def read_json(path: Path, expected: str) -> object:
    """A layout file's JSON, or a TourError naming the file and what was ``expected``."""
    return load_layout_json(path.read_bytes(), str(path), expected)


#: how far outside [0, 1] a W/D/O's normalised column may lie (rounding at the seam)
U_TOLERANCE = 0.01


def room_layout_from_horizon_net(
    path: Path,
    pano_id: str,
    camera_height_m: float,
    ceiling_height_m: float,
    warnings: list[str] | None = None,
) -> RoomLayout:
    document = read_json(path, "a HorizonNet JSON file")
    return room_layout_from_horizon_net_document(
        document, path, pano_id, camera_height_m, ceiling_height_m, warnings
    )


def room_layout_from_horizon_net_document(
    document: dict,
    path: Path,
    pano_id: str,
    camera_height_m: float,
    ceiling_height_m: float,
    warnings: list[str] | None = None,
) -> RoomLayout:
    """A HorizonNet-format prediction -> RoomLayout. ``path`` names the file in messages.

    Fields the layout model adds are honoured when present: ``room_shape.ceiling_height_m``
    (else ``ceiling_height_m`` is used) and ``room_found``: a pano in which no room was
    found keeps its boundary but no windows, doors or openings, so it aligns with nothing
    and stays in its own component, and ``warnings`` says so.
    """
    try:
        predictions = document["predictions"]
        width = int(predictions["image_width"])
        height = int(predictions["image_height"])
        room_shape = predictions["room_shape"]
        raw = room_shape["raw_predictions"]
        rows = np.asarray(raw["floor_boundary"], dtype=np.float64)
        uncertainty = np.asarray(raw["floor_boundary_uncertainty"], dtype=np.float64)
        features = predictions["wall_features"]
        if not isinstance(features, dict):
            raise TypeError("wall_features")
    except (KeyError, TypeError, ValueError, OverflowError) as error:
        raise TourError(
            f"{path}: not in HorizonNet prediction format (missing or malformed {error}); "
            "expected predictions.room_shape.raw_predictions.floor_boundary etc."
        ) from None
    if not (0 < width <= 65536 and 0 < height <= 32768):
        raise TourError(
            f"{path}: image_width and image_height must be positive, at most 65536 x 32768"
        )
    if rows.shape != (width,) or uncertainty.shape != (width,):
        raise TourError(
            f"{path}: floor_boundary and floor_boundary_uncertainty need {width} values (image_width)"
        )
    if not (np.all(np.isfinite(rows)) and np.all(np.isfinite(uncertainty))):
        raise TourError(
            f"{path}: floor_boundary and floor_boundary_uncertainty must be finite numbers "
            "(found NaN or infinity)"
        )
    if rows.min() < -1.0 or rows.max() > height:
        raise InputError(
            f"{path}: floor_boundary rows must lie in the image (0 to image_height {height}), "
            f"got {rows.min():g} to {rows.max():g}",
            "invalid_layout",
        )
    u = (np.arange(width) + 0.5) / width
    v = (rows + 0.5) / height
    polygon = cv.floor_points_from_boundary(u, v, camera_height_m)
    distance = np.hypot(polygon[:, 0], polygon[:, 1])
    confidence = boundary_confidence(distance, camera_height_m, uncertainty * np.pi / height)

    room_found = predictions.get("room_found", True) is not False
    if not room_found and warnings is not None:
        problem = predictions.get("problem") or "no room found"
        warnings.append(
            f"{path}: pano {pano_id}: the layout model found no room ({problem}); "
            "it is left in its own component"
        )
    wdos = []
    for kind in cv.WDO_TYPES:
        extents = features.get(kind, []) if room_found else []
        if not isinstance(extents, list):
            raise TourError(f"{path}: wall_features.{kind} must be a list of [u_start, u_end]")
        for extent in extents:
            try:
                u_ends = [float(x) for x in extent]
            except (TypeError, ValueError, OverflowError):
                u_ends = []
            if len(u_ends) != 2 or not np.all(np.isfinite(u_ends)):
                raise TourError(f"{path}: wall_features.{kind} entries must be [u_start, u_end]")
            if not all(-U_TOLERANCE <= u <= 1.0 + U_TOLERANCE for u in u_ends):
                raise InputError(
                    f"{path}: wall_features.{kind} has [{u_ends[0]:g}, {u_ends[1]:g}]; extents "
                    "are image columns normalised to [0, 1]",
                    "invalid_layout",
                )
            ends = []
            for u_end in u_ends:
                column = float(np.clip(u_end, 0.0, 1.0)) * width - 0.5
                row = np.interp(column, np.arange(width), rows, period=width)
                ends.append(
                    cv.floor_points_from_boundary(
                        np.array(u_end), np.array((row + 0.5) / height), camera_height_m
                    )
                )
            if np.linalg.norm(ends[1] - ends[0]) < 1e-3:
                continue
            # Image order left to right: the camera is on the left of start -> end.
            wdos.append(WDO(kind, ends[0], ends[1]))

    # The SALVe HorizonNet predicts ceiling corners mirrored from floor corners (no height
    # information), so the ceiling height is the caller's unless the file gives one.
    ceiling = room_shape.get("ceiling_height_m")
    if isinstance(ceiling, int | float) and np.isfinite(ceiling) and 0.5 < ceiling < 10.0:
        ceiling_height_m = float(ceiling)
    return RoomLayout(
        pano_id, polygon, confidence, wdos, camera_height_m, ceiling_height_m, "horizon_net"
    )
