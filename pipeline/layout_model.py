"""Room layouts read from the pixels: the shipped ONNX layout model and its post-processing.

:class:`LayoutModel` runs ``models/layout.onnx`` with onnxruntime (refusing a file whose
sha256 or input spec disagrees with its card ``models/layout.json``). Per image column
it gives the floor and ceiling boundary, the floor boundary's uncertainty, a corner
score and none / door / window / opening scores. :func:`decode_columns` turns that into
a room (no torch here):

* the floor polygon: the per-column boundary projected onto the floor, then fitted
  wall by wall between the detected corners. A wall is snapped to the room's dominant
  axes only where its fitted direction is already within ``snap_deg`` of one, so
  angled walls, bays and L shapes keep their measured directions;
* windows, doors and openings as runs of columns of one class;
* the ceiling height, from the floor and ceiling boundaries of the same columns;
* ``room_found``: False for a pano in which no room is seen (a flat or dark image,
  a boundary at the horizon, a very uncertain or implausible room).

:func:`horizon_net_document` writes all of it in the HorizonNet format that
``--layouts horizon_net`` reads, so reading the files back gives the same layouts.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from shapely.geometry import Point, Polygon

from pipeline import conventions as cv
from pipeline.data import ModelError
from pipeline.files import file_sha256, readable_json
from pipeline.layout import boundary_confidence
from pipeline.synth import project

MODEL_DIR = Path(__file__).resolve().parents[1] / "models"
DEFAULT_MODEL = MODEL_DIR / "layout.onnx"
#: Columns of the HorizonNet-format files (what ``--layouts horizon_net`` reads).
HN_WIDTH, HN_HEIGHT = 1024, 512


@dataclass(frozen=True)
class PostProcessing:
    """The post-processing's constants (chosen on held-out synthetic homes,
    ``bench/layout_postprocess_sweep.py``)."""

    #: Fitted walls within this many degrees of the room's dominant axes are snapped to them.
    snap_deg: float = 8.0
    #: A corner is a local maximum of the corner probability at least this high.
    corner_threshold: float = 0.5
    #: The wall fit replaces the per-column boundary only where they overlap this much.
    fit_min_iou: float = 0.93


DEFAULT_POST_PROCESSING = PostProcessing()
#: Fewest model columns a window, door or opening spans.
MIN_WDO_COLUMNS = 2
#: A pano counts as showing no room when its grey levels vary less than this ...
MIN_IMAGE_STD = 0.02
#: ... or the median floor boundary is no lower than this normalised row (the horizon is 0.5),
MIN_MEDIAN_FLOOR_V = 0.52
#: ... or the median floor-boundary uncertainty exceeds this many pixels of a 512-row image
#: (held-out synthetic rooms: at most 12; black, noise and outdoor-like images: 35 or more),
MAX_MEDIAN_UNCERTAINTY_PX = 20.0
#: ... or no wall-wall corner scores this high (held-out rooms: 0.68 or more; those images:
#: under 0.5),
MIN_CORNER_SCORE = 0.5
#: ... or the room's floor area falls outside this range (square meters).
ROOM_AREA_RANGE_M2 = (0.8, 250.0)
#: Views averaged at inference: (mirrored, columns rolled). A roll by an odd number of
#: columns changes the phase of the network's stride-2 columns; a mirror is a new view.
TEST_VIEWS: tuple[tuple[bool, int], ...] = ((False, 0), (True, 0), (False, 1), (True, 1))
#: Where a reconstruction writes the layout model's files (``OUT_DIR/layouts/<stem>.json``).
LAYOUTS_DIR = "layouts"


class LayoutModelError(ModelError):
    """The deployed layout model is missing, corrupt or not the one its card describes
    (a server problem, never the user's tour)."""


@dataclass
class DecodedLayout:
    """One pano's room from the model's column outputs (pano frame, meters)."""

    floor_v: np.ndarray  # (W,) normalised rows of the network's floor boundary
    uncertainty_px: np.ndarray  # (W,) 1-sigma of the floor boundary, pixels of a 512-row image
    ceiling_v: np.ndarray  # (W,)
    corner: np.ndarray  # (W,) corner probability
    wdo_class: np.ndarray  # (W,) 0 none, 1 door, 2 window, 3 opening
    raw_polygon: np.ndarray  # (W, 2) the boundary projected, one vertex per column
    polygon: np.ndarray  # (N, 2) the fitted room
    fitted: bool  # whether the wall fit was kept (else polygon is raw_polygon)
    features: dict[str, list[list[float]]]  # kind -> [u_start, u_end] extents
    ceiling_height_m: float
    room_found: bool
    problem: str = ""  # why no room was found
    corners_u: list[float] = field(default_factory=list)


def _columns_u(width: int) -> np.ndarray:
    return (np.arange(width) + 0.5) / width


def _corner_columns(corner: np.ndarray, threshold: float) -> np.ndarray:
    """Local maxima (circular, +-2 columns) above the threshold."""
    width = len(corner)
    neighbourhood = np.stack([np.roll(corner, s) for s in (-2, -1, 1, 2)])
    peak = (corner >= threshold) & (corner >= neighbourhood.max(axis=0))
    # a plateau of equal values: keep its first column
    peak &= ~((corner == np.roll(corner, 1)) & np.roll(peak, 1))
    return np.nonzero(peak)[0] if width else np.zeros(0, dtype=int)


def _fit_line(points: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted total least squares: (point on the line, unit direction)."""
    w = weights / weights.sum()
    centre = (points * w[:, None]).sum(axis=0)
    offsets = points - centre
    covariance = (offsets * w[:, None]).T @ offsets
    _, vectors = np.linalg.eigh(covariance)
    return centre, vectors[:, -1]


def _intersect(p: np.ndarray, d: np.ndarray, q: np.ndarray, e: np.ndarray) -> np.ndarray | None:
    """Intersection of lines p + s d and q + t e (None when nearly parallel)."""
    denom = d[0] * e[1] - d[1] * e[0]
    if abs(denom) < np.sin(np.deg2rad(20.0)):
        return None
    s = ((q[0] - p[0]) * e[1] - (q[1] - p[1]) * e[0]) / denom
    return p + s * d


def _ray_hit(theta: float, p: np.ndarray, d: np.ndarray) -> np.ndarray | None:
    """Where the camera's ray at azimuth theta meets the line p + s d (None if behind)."""
    r = np.array([np.cos(theta), np.sin(theta)])
    denom = r[0] * d[1] - r[1] * d[0]
    if abs(denom) < 1e-6:
        return None
    t = (p[0] * d[1] - p[1] * d[0]) / denom
    return t * r if t > 0 else None


def fit_walls(
    raw_polygon: np.ndarray,
    confidence: np.ndarray,
    corner_columns: np.ndarray,
    settings: PostProcessing = DEFAULT_POST_PROCESSING,
) -> np.ndarray | None:
    """A polygon of straight walls fitted to the per-column boundary between corners.

    Walls within ``settings.snap_deg`` of the dominant axes (a length-weighted circular mean of
    wall directions modulo 90 degrees) take the axis direction; other walls keep theirs.
    Where two consecutive walls are nearly parallel (a wall hidden behind a corner), the
    corner column's ray gives one vertex on each. None when no valid room comes out.
    """
    width = len(raw_polygon)
    if len(corner_columns) < 3:
        return None
    theta = cv.column_to_azimuth(_columns_u(width))
    lines = []
    for k, c0 in enumerate(corner_columns):
        c1 = corner_columns[(k + 1) % len(corner_columns)]
        span = (c1 - c0) % width
        columns = (c0 + 1 + np.arange(max(span - 1, 0))) % width
        if len(columns) > 4:
            columns = columns[1:-1]  # the columns next to a corner straddle two walls
        if len(columns) < 2:
            return None
        centre, direction = _fit_line(raw_polygon[columns], confidence[columns] + 1e-6)
        lines.append((centre, direction, float(confidence[columns].sum()) * span))
    angles = np.array([np.arctan2(d[1], d[0]) for _, d, _ in lines])
    weights = np.array([w for _, _, w in lines])
    axis = np.angle(np.sum(weights * np.exp(4j * angles))) / 4.0
    # once more from the walls near those axes only, so angled walls do not pull them
    near = np.abs(cv.wrap_angle(4.0 * (angles - axis))) / 4.0 < np.deg2rad(settings.snap_deg)
    if near.any():
        axis = np.angle(np.sum((weights * near) * np.exp(4j * angles))) / 4.0
    snapped = []
    for (centre, direction, _), angle in zip(lines, angles, strict=True):
        offset = cv.wrap_angle(4.0 * (angle - axis)) / 4.0
        if abs(offset) < np.deg2rad(settings.snap_deg):
            angle = angle - offset
            direction = np.array([np.cos(angle), np.sin(angle)])
        snapped.append((centre, direction))
    vertices = []
    for k, c1 in enumerate(corner_columns):
        p, d = snapped[k - 1]  # the wall ending at corner c1
        q, e = snapped[k]  # the wall starting there
        point = _intersect(p, d, q, e)
        raw_corner = raw_polygon[c1]
        far = point is None or np.linalg.norm(point - raw_corner) > 0.5 + 0.2 * np.linalg.norm(
            raw_corner
        )
        if not far:
            vertices.append(point)
            continue
        # an occluding corner: one vertex on each wall, on the corner column's ray
        for line in ((p, d), (q, e)):
            hit = _ray_hit(float(theta[c1]), *line)
            if hit is None:
                return None
            vertices.append(hit)
    polygon = np.asarray(vertices)
    shape = Polygon(polygon)
    raw_shape = Polygon(raw_polygon).buffer(0)
    if not shape.is_valid or not shape.contains(Point(0.0, 0.0)) or raw_shape.area <= 0:
        return None
    union = shape.union(raw_shape).area
    if union <= 0 or shape.intersection(raw_shape).area / union < settings.fit_min_iou:
        return None  # the fit disagrees with what the columns see: keep the columns
    return polygon


def _wdo_extents(wdo_class: np.ndarray) -> dict[str, list[list[float]]]:
    """Runs of columns of one class -> [u_start, u_end] extents (a run may wrap around)."""
    width = len(wdo_class)
    out: dict[str, list[list[float]]] = {kind: [] for kind in cv.WDO_TYPES}
    if not wdo_class.any():
        return out
    start = int(np.argmin(wdo_class != 0)) if (wdo_class == 0).any() else 0
    rolled = np.roll(wdo_class, -start)
    k = 0
    while k < width:
        label = int(rolled[k])
        end = k
        while end + 1 < width and rolled[end + 1] == label:
            end += 1
        if label and end - k + 1 >= MIN_WDO_COLUMNS:
            u0 = ((k + start) % width) / width
            u1 = ((end + 1 + start) % width) / width
            out[cv.WDO_TYPES[label - 1]].append([round(u0, 6), round(u1, 6)])
        k = end + 1
    return out


def _ceiling_height(
    floor_v: np.ndarray, ceiling_v: np.ndarray, camera_height_m: float, weights: np.ndarray
) -> float:
    depression = np.maximum(-cv.row_to_elevation(floor_v), np.deg2rad(1.0))
    distance = camera_height_m / np.tan(depression)
    elevation = np.maximum(cv.row_to_elevation(ceiling_v), np.deg2rad(1.0))
    heights = camera_height_m + distance * np.tan(elevation)
    order = np.argsort(heights)
    cumulative = np.cumsum(weights[order])
    median = heights[order][np.searchsorted(cumulative, cumulative[-1] / 2)]
    return float(np.clip(median, camera_height_m + 0.3, 6.0))


def decode_columns(
    columns: np.ndarray,
    camera_height_m: float,
    image_std: float | None = None,
    settings: PostProcessing = DEFAULT_POST_PROCESSING,
) -> DecodedLayout:
    """The model's (8, W) column outputs -> a room (see the module docstring).

    ``image_std``: the grey-level spread of the model's input, for the no-room verdict on a
    flat image; ``settings``: the post-processing's constants.
    """
    floor_v = np.clip(columns[0].astype(np.float64), 0.5 + 1e-3, 1.0)
    scale = np.exp(columns[1].astype(np.float64))
    uncertainty_px = np.sqrt(2.0) * scale * HN_HEIGHT  # Laplace standard deviation
    ceiling_v = np.clip(columns[2].astype(np.float64), 0.0, 0.5 - 1e-3)
    corner = 1.0 / (1.0 + np.exp(-columns[3].astype(np.float64)))
    wdo_class = np.argmax(columns[4:8], axis=0).astype(np.int8)
    width = columns.shape[1]
    u = _columns_u(width)
    raw_polygon = cv.floor_points_from_boundary(u, floor_v, camera_height_m)
    distance = np.hypot(raw_polygon[:, 0], raw_polygon[:, 1])
    confidence = boundary_confidence(distance, camera_height_m, uncertainty_px * np.pi / HN_HEIGHT)
    corner_columns = _corner_columns(corner, settings.corner_threshold)
    fitted_polygon = fit_walls(raw_polygon, confidence, corner_columns, settings)
    polygon = raw_polygon if fitted_polygon is None else fitted_polygon

    problem = ""
    area = Polygon(polygon).buffer(0).area
    median_uncertainty = float(np.median(uncertainty_px))
    if image_std is not None and image_std < MIN_IMAGE_STD:
        problem = f"the image is nearly uniform (grey-level spread {image_std:.3f})"
    elif np.median(columns[0]) < MIN_MEDIAN_FLOOR_V:
        problem = "no floor-wall boundary below the horizon"
    elif median_uncertainty > MAX_MEDIAN_UNCERTAINTY_PX:
        problem = f"the floor boundary is too uncertain (median {median_uncertainty:.1f} px)"
    elif corner.max() < MIN_CORNER_SCORE:
        problem = f"no wall-wall corner is seen (best corner score {corner.max():.2f})"
    elif not ROOM_AREA_RANGE_M2[0] <= area <= ROOM_AREA_RANGE_M2[1]:
        problem = f"implausible room area {area:.1f} m²"
    return DecodedLayout(
        floor_v=floor_v,
        uncertainty_px=uncertainty_px,
        ceiling_v=ceiling_v,
        corner=corner,
        wdo_class=wdo_class,
        raw_polygon=raw_polygon,
        polygon=polygon,
        fitted=fitted_polygon is not None,
        features=_wdo_extents(wdo_class),
        ceiling_height_m=_ceiling_height(floor_v, ceiling_v, camera_height_m, confidence),
        room_found=not problem,
        problem=problem,
        corners_u=[float(x) for x in u[corner_columns]],
    )


def _resample(values: np.ndarray, width: int) -> np.ndarray:
    """Per-column values at another column count (circular linear interpolation)."""
    source = _columns_u(len(values))
    return np.interp(_columns_u(width), source, values, period=1.0)


def horizon_net_document(decoded: DecodedLayout, camera_height_m: float) -> dict:
    """The HorizonNet-format JSON of a decoded layout (what ``--layouts horizon_net`` reads).

    ``floor_boundary`` is the fitted room ray-cast per column; the network's own boundary
    stays in ``network_floor_boundary``. Added fields: ``ceiling_height_m``,
    ``camera_height_m``, ``room_found`` and ``problem``, ``layout_model``.
    """
    theta = cv.column_to_azimuth(_columns_u(HN_WIDTH))
    distance = project.ray_distances(decoded.polygon, theta)
    raw_rows = _resample(decoded.floor_v, HN_WIDTH) * HN_HEIGHT - 0.5
    if np.all(np.isfinite(distance)):
        points = np.stack([distance * np.cos(theta), distance * np.sin(theta)], axis=1)
        _, v = cv.floor_points_to_boundary(points, camera_height_m)
        rows = v * HN_HEIGHT - 0.5
    else:
        rows = raw_rows
    ceiling_rows = _resample(decoded.ceiling_v, HN_WIDTH) * HN_HEIGHT - 0.5
    uncertainty = _resample(decoded.uncertainty_px, HN_WIDTH)
    if decoded.fitted:
        corners_u, corners_v = cv.floor_points_to_boundary(decoded.polygon, camera_height_m)
    else:  # the detected corners on the network's boundary
        corners_u = np.asarray(decoded.corners_u)
        corners_v = np.interp(
            corners_u, _columns_u(len(decoded.floor_v)), decoded.floor_v, period=1.0
        )
    corners = []
    for k in np.argsort(corners_u, kind="stable"):
        corners += [[float(corners_u[k]), float(1.0 - corners_v[k])]]
        corners += [[float(corners_u[k]), float(corners_v[k])]]

    def rounded(values: np.ndarray) -> list[float]:
        return [round(float(x), 4) for x in values]

    return {
        "predictions": {
            "image_width": HN_WIDTH,
            "image_height": HN_HEIGHT,
            "room_shape": {
                "corners_in_uv": corners,
                "raw_predictions": {
                    "floor_boundary": rounded(rows),
                    "floor_boundary_uncertainty": rounded(uncertainty),
                    "network_floor_boundary": rounded(raw_rows),
                    "ceiling_boundary": rounded(ceiling_rows),
                },
                "ceiling_height_m": round(decoded.ceiling_height_m, 4),
                "camera_height_m": round(float(camera_height_m), 4),
                "wall_fit": decoded.fitted,
            },
            "wall_features": decoded.features,
            "room_found": decoded.room_found,
            "problem": decoded.problem,
            "layout_model": "panoplan layout.onnx",
        }
    }


def document_bytes(document: dict) -> bytes:
    """A layout document as written to disk (deterministic: same document, same bytes)."""
    return readable_json(document).encode()


@dataclass
class LayoutModel:
    """The shipped layout model, checked against its card, run by onnxruntime."""

    path: Path
    card: dict
    session: object
    width: int
    height: int

    @classmethod
    def load(cls, path: Path | str | None = None, threads: int | None = None) -> LayoutModel:
        import onnxruntime as ort

        path = Path(path) if path else DEFAULT_MODEL
        card_path = path.with_suffix(".json")
        if not path.is_file():
            raise LayoutModelError(f"{path}: the layout model file is missing")
        if not card_path.is_file():
            raise LayoutModelError(f"{card_path}: the layout model's card is missing")
        try:
            card = json.loads(card_path.read_text())
            expected = card["sha256"]
            spec = card["input"]
            width, height = int(spec["width"]), int(spec["height"])
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as error:
            raise LayoutModelError(f"{card_path}: not a layout model card ({error})") from None
        actual = file_sha256(path)
        if actual != expected:
            raise LayoutModelError(
                f"{path}: sha256 {actual[:12]}… does not match its card {card_path.name} "
                f"({str(expected)[:12]}…); the file is corrupt or not the model the card describes"
            )
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads or int(os.environ.get("OMP_NUM_THREADS", "0") or 0)
        options.inter_op_num_threads = 1
        try:
            session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        except Exception as error:  # onnxruntime raises its own exception types
            raise LayoutModelError(f"{path}: onnxruntime cannot load it ({error})") from None
        inputs = session.get_inputs()
        shape = inputs[0].shape if len(inputs) == 1 else None
        if (
            shape is None
            or inputs[0].name != spec.get("name")
            or len(shape) != 4
            or list(shape[1:]) != [3, height, width]
        ):
            found = [(i.name, i.shape) for i in inputs]
            raise LayoutModelError(
                f"{path}: input {found} does not match its card "
                f"({spec.get('name')!r}, [batch, 3, {height}, {width}])"
            )
        return cls(path, card, session, width, height)

    def prepare(self, image_bgr: np.ndarray) -> tuple[np.ndarray, float]:
        """A pano (BGR uint8, any 2:1 size) -> the model's input (3, H, W) and its grey spread."""
        small = cv2.resize(image_bgr, (self.width, self.height), interpolation=cv2.INTER_AREA)
        rgb = small[..., ::-1].astype(np.float32) / 255.0
        return np.ascontiguousarray(rgb.transpose(2, 0, 1)), float(rgb.mean(axis=2).std())

    def run(
        self, batch: np.ndarray, views: tuple[tuple[bool, int], ...] = TEST_VIEWS
    ) -> np.ndarray:
        """(N, 3, H, W) prepared inputs -> (N, 8, W) column outputs, averaged over ``views``.

        A view is (mirrored, columns rolled): the panorama seen mirrored and turned, whose
        outputs are turned and mirrored back before averaging (logits and rows alike).
        """
        inputs = []
        for mirrored, shift in views:
            view = np.roll(batch, shift, axis=-1)
            inputs.append(view[..., ::-1] if mirrored else view)
        name = self.session.get_inputs()[0].name
        outputs = self.session.run(None, {name: np.ascontiguousarray(np.concatenate(inputs))})[0]
        n = len(batch)
        total = np.zeros_like(outputs[:n])
        for k, (mirrored, shift) in enumerate(views):
            out = outputs[k * n : (k + 1) * n]
            out = out[..., ::-1] if mirrored else out
            total += np.roll(out, -shift, axis=-1)
        return total / len(views)


def predict_layouts(
    panos: list,
    camera_height_m: float,
    model_path: Path | str | None = None,
    progress=None,
    batch: int = 8,
) -> dict[str, dict]:
    """HorizonNet-format documents of every pano, read by the layout model.

    ``panos``: :class:`pipeline.data.Pano` items; ``progress(fraction)`` after each batch.
    """
    from pipeline.tour import read_image

    model = LayoutModel.load(model_path)
    documents: dict[str, dict] = {}
    for start in range(0, len(panos), batch):
        part = panos[start : start + batch]
        prepared = [model.prepare(read_image(pano)) for pano in part]
        columns = model.run(np.stack([x for x, _ in prepared]))
        for pano, (_, spread), output in zip(part, prepared, columns, strict=True):
            decoded = decode_columns(output, camera_height_m, spread)
            documents[pano.pano_id] = horizon_net_document(decoded, camera_height_m)
        if progress is not None:
            progress(min(1.0, (start + len(part)) / len(panos)))
    return documents
