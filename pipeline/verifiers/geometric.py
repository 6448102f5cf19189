"""The geometric verifier: a learning-free score of each alignment hypothesis.

Per hypothesis, pano b's layout is placed in pano a's frame and compared with a's:

* ``iou``: overlap of the two room shapes (same room: high; across a wall: ~0).
* ``penetration_a`` / ``penetration_b``: the share of one contour lying deep inside the
  other's free space (walls cutting through a room the other camera sees empty).
* ``camera_in_other``: how many of the two cameras stand inside the other's room.
* ``wall_agreement``: the share of b's contour within 0.15 m of a's contour.
* ``wdo_matches`` / ``wdo_clashes``: other W/D/O of b landing on a W/D/O of a of the same /
  another type.
* ``floor_ncc`` / ``ceiling_ncc``: normalised cross-correlation of the overlapping BEV
  textures, and ``bev_overlap``, the overlapping share.
* ``width_ratio`` of the matched pair.
* ``door_view_ncc``: across a wall, each camera sees a wedge of the other room's floor
  through the door or opening; its texture there must match what the other pano saw of its
  own floor (NCC, both ways, averaged).

The score is a logistic function of these features, one set of weights per rotation case.
The weights (``WEIGHTS``) are fitted by ``bench/calibrate_geometric.py`` on the project's own
synthetic tours (never on ZInD); they are constants here, so nothing is learned at run time.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import cv2
import numpy as np
import shapely
from shapely.geometry import Polygon

from pipeline import bev as bev_lib
from pipeline import conventions as cv
from pipeline.bev import PanoBEV
from pipeline.data import Tour
from pipeline.hypotheses import Hypotheses
from pipeline.layout import sample_contour

RESOLUTION_M = 0.05
SIZE = int(bev_lib.EXTENT_M / RESOLUTION_M)
WDO_MATCH_DISTANCE_M = 0.3
WALL_AGREEMENT_M = 0.15
PENETRATION_DEPTH_M = 0.25
CONTOUR_SAMPLES = 96

FEATURES = (
    "iou",
    "penetration_a",
    "penetration_b",
    "camera_in_other",
    "wall_agreement",
    "wdo_matches",
    "wdo_clashes",
    "floor_ncc",
    "ceiling_ncc",
    "bev_overlap",
    "width_ratio",
    "door_view_ncc",
)

#: Logistic weights per rotation case: bias first, then one per feature (FEATURES order).
#: Fitted by `python bench/calibrate_geometric.py --tours 16` on synthetic tours (12 to fit,
#: 4 held out: precision 0.97 / recall 0.56 at 0.9, 0.99 / 0.49 at 0.95 on the held-out ones).
WEIGHTS = {
    0: np.array(
        [
            -6.429,
            1.584,
            -2.734,
            -0.904,
            0.651,
            2.308,
            1.094,
            0.532,
            3.629,
            1.924,
            0.908,
            0.280,
            0.000,
        ]
    ),
    180: np.array(
        [
            -14.057,
            6.321,
            -10.074,
            -12.972,
            -2.688,
            4.512,
            -2.487,
            0.355,
            4.664,
            -1.038,
            3.695,
            13.708,
            3.836,
        ]
    ),
}


def _ncc_rows(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Normalised cross-correlation of each row of x and y (one image's masked pixels a row);
    0 where either row is flat. On C-ordered rows numpy sums each row pairwise, as it would a
    1-D array, so a value does not depend on the other rows (a strided row is summed in order)."""
    x = x.astype(np.float64, order="C")
    y = y.astype(np.float64, order="C")
    # sum / count is what ndarray.mean computes, without its Python overhead.
    x -= x.sum(axis=1, keepdims=True) / x.shape[1]
    y -= y.sum(axis=1, keepdims=True) / y.shape[1]
    denominator = np.sqrt((x * x).sum(axis=1) * (y * y).sum(axis=1))
    return np.divide(
        (x * y).sum(axis=1), denominator, out=np.zeros(len(x)), where=denominator > 1e-9
    )


def _wdo_agreement(
    centres_a: np.ndarray,
    kinds_a: np.ndarray,
    centres_b: np.ndarray,
    kinds_b: np.ndarray,
    rotations: np.ndarray,
    translations: np.ndarray,
    skip_a: np.ndarray,
    skip_b: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Per hypothesis of one pano pair (rotation (m, 2, 2) and translation (m, 2) of b in a):
    the other W/D/O of b (centres and kinds in b's frame) landing on one of a's of the same /
    another type, the matched pair (``skip_a``, ``skip_b``, (m,)) left out."""
    # rotations.transpose: the same operands as conventions.transform_points' ``@ rotation.T``.
    placed_b = centres_b @ rotations.transpose(0, 2, 1) + translations[:, None]  # (m, nb, 2)
    distance = np.linalg.norm(centres_a[None, :, None] - placed_b[:, None], axis=3)
    close = distance < WDO_MATCH_DISTANCE_M  # (m, na, nb)
    rows = np.arange(len(close))
    close[rows, skip_a, :] = False
    close[rows, :, skip_b] = False
    same = kinds_a[:, None] == kinds_b[None]
    return (close & same).any(axis=2).sum(axis=1), (close & ~same).any(axis=2).sum(axis=1)


DOOR_VIEW_DEPTH_M = 3.0
DOOR_VIEW_MIN_PIXELS = 80


def door_view_mask(wdo_start: np.ndarray, wdo_end: np.ndarray) -> np.ndarray:
    """Pixels (SIZE x SIZE grid, the pano's frame) of the wedge seen through a W/D/O."""
    far = [p + DOOR_VIEW_DEPTH_M * p / max(np.linalg.norm(p), 1e-6) for p in (wdo_start, wdo_end)]
    corners = np.array([wdo_start, far[0], far[1], wdo_end])
    transform = bev_lib.pixel_from_frame(SIZE, RESOLUTION_M)
    pixels = corners @ transform[:2, :2].T + transform[:2, 2]
    mask = np.zeros((SIZE, SIZE), np.uint8)
    cv2.fillPoly(mask, [np.round(pixels).astype(np.int32)], 1)
    return mask > 0


def _warp_matrices(poses: np.ndarray, cos: np.ndarray, sin: np.ndarray) -> np.ndarray:
    """(n, 2, 3): ``bev.warp_matrix(pose, SIZE, RESOLUTION_M, SIZE, RESOLUTION_M)`` for n poses
    (cos and sin of their yaw given) at once, the same products in the same order."""
    pixel_from_frame = bev_lib.pixel_from_frame(SIZE, RESOLUTION_M)
    a_T_b = np.zeros((len(poses), 3, 3))
    a_T_b[:, 0] = np.column_stack([cos, -sin, poses[:, 0]])
    a_T_b[:, 1] = np.column_stack([sin, cos, poses[:, 1]])
    a_T_b[:, 2, 2] = 1.0
    frame_from_pixel = bev_lib.frame_from_pixel(SIZE, RESOLUTION_M)
    return (pixel_from_frame @ a_T_b @ frame_from_pixel)[:, :2]


def _warp(
    view: np.ndarray, matrix: np.ndarray, interpolation: int = cv2.INTER_LINEAR, dst=None
) -> np.ndarray:
    """``bev.warp_to`` on the SIZE grid at RESOLUTION_M, given the warp matrix."""
    return cv2.warpAffine(view, matrix, (SIZE, SIZE), dst=dst, flags=interpolation, borderValue=0)


def _warp_window(
    view: np.ndarray,
    window: tuple[int, int, int, int],
    matrix: np.ndarray,
    interpolation: int = cv2.INTER_LINEAR,
) -> np.ndarray:
    """:func:`_warp`, computed only inside (x, y, w, h)."""
    x, y, w, h = window
    matrix = matrix.copy()
    matrix[:, 2] -= (x, y)
    return cv2.warpAffine(view, matrix, (w, h), flags=interpolation, borderValue=0)


# Colour agreement through a door or opening (``door_view_colour=True``): texture
# correlation misses the strongest cue, the other room's floor *material* (grey carpet
# seen through the door of a wood-floored room). Per direction, over the wedge's pixels
# that lie outside this pano's room and inside the other's: the median chroma distance
# (CIELAB a*b*, /100), the median lightness difference (/100), the |log| ratio of mean
# lightness (exposure differs per camera), the share of the wedge the other room fills,
# and whether the view was seen at all (the others are 0 when not).
#
# A real camera exposes and white-balances for its own room, so one direction's colours
# differ by the two cameras' gains even where the hypothesis is right. Seen both ways,
# the gains cancel: a's view of b's floor over b's own view of it, times b's view of a's
# floor over a's own, is 1 for a right hypothesis whatever each camera's gain. The
# ``door_view_two_way_*`` features are the size of that product's logarithm (mean
# lightness), and of the sum of the two directions' signed median differences (lightness,
# and chroma as an a*b* vector), where both directions are seen; 0 otherwise, as
# ``door_view_both_seen`` says.

#: The one-direction features, averaged over the directions seen.
ONE_WAY_FEATURES = (
    "door_view_chroma",
    "door_view_lightness",
    "door_view_exposure",
    "door_view_fill",
    "door_view_seen",
)
#: The two-way features, where both directions are seen.
TWO_WAY_FEATURES = (
    "door_view_two_way_exposure",
    "door_view_two_way_lightness",
    "door_view_two_way_chroma",
    "door_view_both_seen",
)
DOOR_VIEW_COLOUR_FEATURES = ONE_WAY_FEATURES + TWO_WAY_FEATURES
ONE_WAY = len(ONE_WAY_FEATURES)


@dataclass
class _DirectionColour:
    """One direction of the door view's colour: its features and its signed differences."""

    features: tuple[float, float, float, float, float]  # the ONE_WAY features
    signed: np.ndarray  # (4,): log mean-lightness ratio, median L*, a*, b* differences (/100)


def _door_view_colour(this: np.ndarray, other: np.ndarray, wedge_pixels: int) -> _DirectionColour:
    """The colour of one direction: ``this`` and ``other`` (P, 3) are the CIELAB colours of
    the region's P pixels (at least DOOR_VIEW_MIN_PIXELS // 2), ``wedge_pixels`` the
    wedge's size."""
    difference = this - other
    log_ratio = float(np.log((this[:, 0].mean() + 1.0) / (other[:, 0].mean() + 1.0)))
    features = (
        _median(np.linalg.norm(difference[:, 1:], axis=1)) / 100.0,
        _median(np.abs(difference[:, 0])) / 100.0,
        abs(log_ratio),
        float(len(this)) / max(float(wedge_pixels), 1.0),
        1.0,
    )
    signed = [log_ratio] + [_median(difference[:, c]) / 100.0 for c in range(3)]
    return _DirectionColour(features, np.array(signed))


def _two_way(forward: _DirectionColour, backward: _DirectionColour) -> tuple[float, ...]:
    """The door_view_two_way_* features and door_view_both_seen, both directions seen."""
    total = forward.signed + backward.signed
    return abs(float(total[0])), abs(float(total[1])), float(np.hypot(total[2], total[3])), 1.0


def _median(values: np.ndarray) -> float:
    """``np.median`` of a 1-D array without NaNs, the same value, a fifth of its overhead."""
    n = len(values)
    middle = np.partition(values, (n - 1) // 2 if n % 2 else (n // 2 - 1, n // 2))
    if n % 2:
        return float(middle[n // 2])
    return float((middle[n // 2 - 1] + middle[n // 2]) / 2)


#: Hypotheses per vectorised batch: bounds memory (CONTOUR_SAMPLES shapely points each)
#: and paces the progress callback.
BATCH = 256


@dataclass
class _PanoGeometry:
    """Per pano, indexed like ``pano_ids``: the layout pieces every hypothesis reuses."""

    shapes: np.ndarray  # (P,) object: the simplified, valid room polygon, prepared
    inner: np.ndarray  # (P,) object: the room shrunk by PENETRATION_DEPTH_M, prepared
    boundaries: np.ndarray  # (P,) object: the room's boundary, prepared
    wall_bounds: np.ndarray  # (P, 4) the boundary's bounding box: x min, y min, x max, y max
    samples: np.ndarray  # (P, CONTOUR_SAMPLES, 2) points evenly spaced on the layout contour
    wdo_centres: list[np.ndarray]  # (k, 2) per pano
    wdo_kinds: list[np.ndarray]  # (k,) per pano


def _pano_geometry(tour: Tour, ids: list[str]) -> _PanoGeometry:
    shapes = [shapely.make_valid(Polygon(tour.layouts[pid].polygon).simplify(0.02)) for pid in ids]
    inner = [shape.buffer(-PENETRATION_DEPTH_M) for shape in shapes]
    boundaries = [shape.boundary for shape in shapes]
    for geometry in (*shapes, *inner, *boundaries):
        shapely.prepare(geometry)  # each is tested against thousands of hypotheses
    samples = [sample_contour(tour.layouts[pid].polygon, CONTOUR_SAMPLES)[0] for pid in ids]
    return _PanoGeometry(
        np.array(shapes, dtype=object),
        np.array(inner, dtype=object),
        np.array(boundaries, dtype=object),
        shapely.bounds(np.array(boundaries, dtype=object)).reshape(len(ids), 4),
        np.array(samples).reshape(len(ids), CONTOUR_SAMPLES, 2),
        [np.array([w.centre for w in tour.layouts[pid].wdos]).reshape(-1, 2) for pid in ids],
        [np.array([w.kind for w in tour.layouts[pid].wdos]) for pid in ids],
    )


@dataclass
class _PanoViews:
    """A pano's BEV at SIZE: grey floor and ceiling, floor support, and what warps reuse."""

    grey: np.ndarray  # (2, SIZE, SIZE) uint8: floor, ceiling
    mask: np.ndarray  # (SIZE, SIZE) bool floor support
    box: tuple[slice, slice]  # the mask's bounding box: an overlap with it lies inside
    box_pixels: np.ndarray  # the box's pixels' flat indices in the image (_box_pixels)
    mask_pixels: int
    lab: np.ndarray | None  # (SIZE, SIZE, 3) float32 CIELAB floor, for door_view_colour


def _pano_views(view: PanoBEV, lab: bool) -> _PanoViews:
    floor = bev_lib.downsample(view.floor, SIZE)
    grey = np.stack(
        [
            cv2.cvtColor(floor, cv2.COLOR_BGR2GRAY),
            cv2.cvtColor(bev_lib.downsample(view.ceiling, SIZE), cv2.COLOR_BGR2GRAY),
        ]
    )
    mask = bev_lib.downsample(view.floor_mask, SIZE) > 127
    x, y, w, h = cv2.boundingRect(mask.view(np.uint8))
    return _PanoViews(
        grey,
        mask,
        (slice(y, y + h), slice(x, x + w)),
        _box_pixels(slice(y, y + h), slice(x, x + w)),
        int(np.count_nonzero(mask)),
        cv2.cvtColor(floor, cv2.COLOR_BGR2LAB).astype(np.float32) if lab else None,
    )


def _place(geometries: np.ndarray, cos: np.ndarray, sin: np.ndarray, aTb: np.ndarray):
    """geometries[i] moved by the pose aTb[i], all at once: shapely.affinity.affine_transform's
    arithmetic with the matrix [cos, -sin, sin, cos, x, y], so the coordinates are identical."""
    coordinates, index = shapely.get_coordinates(geometries, return_index=True)
    x, y = coordinates[:, 0], coordinates[:, 1]
    c, s = cos[index], sin[index]
    placed = np.column_stack([c * x + (-s) * y + aTb[index, 0], s * x + c * y + aTb[index, 1]])
    return shapely.set_coordinates(geometries.copy(), placed)


def _layout_features(
    geometry: _PanoGeometry,
    pano_a: np.ndarray,
    pano_b: np.ndarray,
    aTb: np.ndarray,
    cos: np.ndarray,
    sin: np.ndarray,
    rotations: np.ndarray,
) -> np.ndarray:
    """(m, 5): FEATURES[:5] (iou, penetration_a, penetration_b, camera_in_other,
    wall_agreement) of m hypotheses; ``cos`` and ``sin`` of the yaw as numpy computes them,
    ``rotations`` (m, 2, 2) as conventions.transform_points does."""
    shape_a = geometry.shapes[pano_a]
    shape_b = _place(geometry.shapes[pano_b], cos, sin, aTb)
    inner_b = _place(geometry.inner[pano_b], cos, sin, aTb)
    shapely.prepare(inner_b)  # faster for its CONTOUR_SAMPLES points; the same answers
    inter = shapely.area(shapely.intersection(shape_a, shape_b))
    union = shapely.area(shapely.union(shape_a, shape_b))
    iou = np.divide(inter, union, out=np.zeros(len(union)), where=union > 0)
    contour_a = geometry.samples[pano_a]  # (m, CONTOUR_SAMPLES, 2)
    # As conventions.transform_points(aTb, samples), hypothesis by hypothesis.
    contour_b = geometry.samples[pano_b] @ rotations.transpose(0, 2, 1) + aTb[:, None, :2]
    penetration_a = shapely.contains_xy(inner_b[:, None], contour_a[..., 0], contour_a[..., 1])
    penetration_b = shapely.contains_xy(
        geometry.inner[pano_a][:, None], contour_b[..., 0], contour_b[..., 1]
    )
    camera_in_other = shapely.contains_xy(shape_a, aTb[:, 0], aTb[:, 1]).astype(
        float
    ) + shapely.contains_xy(shape_b, 0.0, 0.0)
    # wall_agreement: only points inside a's walls' bounding box grown by WALL_AGREEMENT_M
    # (and a margin far above rounding) can be that close; the others' distance is not needed.
    reach = WALL_AGREEMENT_M + 1e-6
    bounds = geometry.wall_bounds[pano_a][:, None]  # (m, 1, 4)
    candidate = np.all(
        (contour_b > bounds[..., :2] - reach) & (contour_b < bounds[..., 2:] + reach), axis=2
    )
    rows, samples = np.nonzero(candidate)
    distance = shapely.distance(
        geometry.boundaries[pano_a][rows], shapely.points(contour_b[rows, samples])
    )
    near_wall = np.zeros(candidate.shape, bool)
    near_wall[rows, samples] = distance < WALL_AGREEMENT_M
    return np.column_stack(
        [
            iou,
            penetration_a.mean(axis=1),
            penetration_b.mean(axis=1),
            camera_in_other,
            near_wall.mean(axis=1),
        ]
    )


def _box_pixels(rows: slice, cols: slice) -> np.ndarray:
    """Flat index into a SIZE x SIZE image of each pixel of its box (rows, cols), row-major:
    ``image.reshape(-1)[_box_pixels(box)[mask.ravel()]]`` is ``image[box][mask]``."""
    return np.arange(SIZE * SIZE).reshape(SIZE, SIZE)[rows, cols].ravel()


@dataclass
class _Wedge:
    """The wedge a pano sees through one of its W/D/O (door_view_mask), in its bounding box."""

    window: tuple[int, int, int, int]  # the box: x, y, w, h
    box: tuple[slice, slice]  # the same as slices
    box_pixels: np.ndarray  # the box's pixels' flat indices in the image (_box_pixels)
    mask: np.ndarray  # (h, w) bool: the wedge in the box
    pixels: int  # the wedge's pixel count


def _wedge(wdo_start: np.ndarray, wdo_end: np.ndarray) -> _Wedge:
    mask = door_view_mask(wdo_start, wdo_end)
    x, y, w, h = cv2.boundingRect(mask.astype(np.uint8))
    box = (slice(y, y + h), slice(x, x + w))
    return _Wedge((x, y, w, h), box, _box_pixels(*box), mask[box], int(np.count_nonzero(mask)))


def _door_view(
    view_this: _PanoViews,
    view_other: _PanoViews,
    matrix: np.ndarray,
    wedge: _Wedge,
    colour: bool,
) -> tuple[float | None, _DirectionColour | None]:
    """One direction of the door view: the texture NCC (None under 200 pixels) and, with
    ``colour``, the colour features (None when too little is seen) of the other pano's floor
    (warped into this frame by ``matrix``) through this pano's wedge."""
    if wedge.mask.size == 0:
        return None, None
    # Only the wedge's bounding box matters: warp just that window.
    warped_mask = (
        _warp_window(view_other.mask.view(np.uint8), wedge.window, matrix, cv2.INTER_NEAREST) > 0
    )
    region = wedge.mask & warped_mask
    ncc = None
    if np.count_nonzero(region) >= 200:  # a texture to correlate
        warped_floor = _warp_window(view_other.grey[0], wedge.window, matrix)
        floor_this = view_this.grey[0][wedge.box]
        ncc = float(_ncc_rows(floor_this[region][None], warped_floor[region][None])[0])
    if not colour:
        return ncc, None
    region &= ~view_this.mask[wedge.box]  # the wedge beyond this pano's own room
    pixels = np.flatnonzero(region)
    if len(pixels) < DOOR_VIEW_MIN_PIXELS // 2:
        return ncc, None
    lab_other = _warp_window(view_other.lab, wedge.window, matrix)
    # (P, 3) arrays, as lab[box][region] would give them, taken by flat index.
    this = np.take(view_this.lab.reshape(-1, 3), wedge.box_pixels[pixels], axis=0)
    other = np.take(lab_other.reshape(-1, 3), pixels, axis=0)
    return ncc, _door_view_colour(this, other, wedge.pixels)


def _overlap_features(
    view_a: _PanoViews, view_b: _PanoViews, matrix: np.ndarray, warped: np.ndarray
) -> tuple[float, float, float]:
    """floor_ncc, ceiling_ncc and bev_overlap of b's BEV warped into a's frame (``matrix``);
    ``warped`` is a (2, SIZE, SIZE) uint8 scratch array for b's grey views."""
    warped_mask = _warp(view_b.mask.view(np.uint8), matrix, cv2.INTER_NEAREST)
    # Only a's mask box can overlap: the pixels there, in the same (row-major) order.
    rows, cols = view_a.box
    both = np.flatnonzero(view_a.mask[rows, cols] & (warped_mask[rows, cols] > 0))
    overlap = float(len(both)) / max(float(view_a.mask_pixels), 1.0)
    if len(both) < 200:
        return 0.0, 0.0, overlap
    for grey, out in zip(view_b.grey, warped, strict=True):
        _warp(grey, matrix, dst=out)
    # Flat indices into the whole image: one take per stack beats boolean masks of the box.
    pixels = view_a.box_pixels[both]
    floor_ncc, ceiling_ncc = _ncc_rows(
        np.take(view_a.grey.reshape(2, -1), pixels, axis=1),
        np.take(warped.reshape(2, -1), pixels, axis=1),
    )
    return float(floor_ncc), float(ceiling_ncc), overlap


def geometric_features(
    hypotheses: Hypotheses,
    tour: Tour,
    bevs: Mapping[str, PanoBEV],
    progress: Callable[[float], None] | None = None,
    door_view_colour: bool = False,
) -> np.ndarray:
    """(n, len(FEATURES)) feature matrix; with ``door_view_colour``, then DOOR_VIEW_COLOUR_FEATURES.

    The layout features are computed BATCH hypotheses at a time, the W/D/O ones a pano pair
    at a time; the BEV warps, one per hypothesis and view, stay a loop. The results are bit
    for bit those of computing each hypothesis on its own.
    """
    ids = hypotheses.pano_ids
    n = len(hypotheses)
    extra = len(DOOR_VIEW_COLOUR_FEATURES) if door_view_colour else 0
    features = np.zeros((n, len(FEATURES) + extra))
    geometry = _pano_geometry(tour, ids)
    views = {pid: _pano_views(bevs[pid], door_view_colour) for pid in ids if pid in bevs}
    pano_a, pano_b, aTb = hypotheses.pano_a, hypotheses.pano_b, hypotheses.aTb
    # The yaw's cos and sin as the per-hypothesis calls compute them: numpy's (shapely's
    # affine_transform, bev.warp_matrix) and math's (conventions.transform_points). A
    # vectorised cos may take another code path and differ in the last bit.
    np_cos = np.array([np.cos(yaw) for yaw in aTb[:, 2]])
    np_sin = np.array([np.sin(yaw) for yaw in aTb[:, 2]])
    cos = np.array([math.cos(yaw) for yaw in aTb[:, 2]])
    sin = np.array([math.sin(yaw) for yaw in aTb[:, 2]])
    rotations = np.stack([np.stack([cos, -sin], 1), np.stack([sin, cos], 1)], 1)  # (n, 2, 2)
    matrices = _warp_matrices(aTb, np_cos, np_sin)
    warped = np.zeros((2, SIZE, SIZE), np.uint8)
    column = {name: j for j, name in enumerate(FEATURES)}

    # W/D/O agreement, one pano pair at a time.
    pairs = pano_a * max(len(ids), 1) + pano_b
    for pair in np.unique(pairs):
        rows = np.flatnonzero(pairs == pair)
        a, b = pano_a[rows[0]], pano_b[rows[0]]
        matches, clashes = _wdo_agreement(
            geometry.wdo_centres[a],
            geometry.wdo_kinds[a],
            geometry.wdo_centres[b],
            geometry.wdo_kinds[b],
            rotations[rows],
            aTb[rows, :2],
            hypotheses.wdo_a[rows],
            hypotheses.wdo_b[rows],
        )
        features[rows, column["wdo_matches"]] = matches
        features[rows, column["wdo_clashes"]] = clashes

    # Width ratio of the matched pair: W/D/O widths flattened over panos, found by offset.
    widths = [np.array([w.width for w in tour.layouts[pid].wdos]) for pid in ids]
    offsets = np.cumsum([0] + [len(w) for w in widths])[:-1]
    flat_widths = np.concatenate([np.zeros(0), *widths])
    width_a = flat_widths[offsets[pano_a] + hypotheses.wdo_a]
    width_b = flat_widths[offsets[pano_b] + hypotheses.wdo_b]
    features[:, column["width_ratio"]] = np.minimum(width_a, width_b) / np.maximum(width_a, width_b)

    wedges: dict[tuple[str, int], _Wedge] = {}  # per pano and W/D/O, made once each

    def door_wedge(pid: str, wdo_index: int) -> _Wedge:
        if (pid, wdo_index) not in wedges:
            wdo = tour.layouts[pid].wdos[wdo_index]
            wedges[pid, wdo_index] = _wedge(wdo.start, wdo.end)
        return wedges[pid, wdo_index]

    for start in range(0, n, BATCH):
        if progress is not None:
            progress(start / n)
        batch = slice(start, min(start + BATCH, n))
        features[batch, :5] = _layout_features(
            geometry,
            pano_a[batch],
            pano_b[batch],
            aTb[batch],
            np_cos[batch],
            np_sin[batch],
            rotations[batch],
        )
        for k in range(batch.start, batch.stop):
            a, b = ids[pano_a[k]], ids[pano_b[k]]
            if a not in views or b not in views:
                continue
            floor_ncc, ceiling_ncc, overlap = _overlap_features(
                views[a], views[b], matrices[k], warped
            )
            features[k, column["floor_ncc"]] = floor_ncc
            features[k, column["ceiling_ncc"]] = ceiling_ncc
            features[k, column["bev_overlap"]] = overlap
            if hypotheses.rotation_case[k] != 180:
                continue
            # Each camera looks through its own W/D/O: a's at b's floor, then b's at a's.
            bTa = cv.inverse(aTb[k])
            backward = bev_lib.warp_matrix(bTa, SIZE, RESOLUTION_M, SIZE, RESOLUTION_M)
            sides = (
                (a, b, matrices[k], hypotheses.wdo_a[k]),
                (b, a, backward, hypotheses.wdo_b[k]),
            )
            door_views, colours = [], []
            for this, other, matrix, wdo_index in sides:
                ncc, seen = _door_view(
                    views[this],
                    views[other],
                    matrix,
                    door_wedge(this, int(wdo_index)),
                    door_view_colour,
                )
                if ncc is not None:
                    door_views.append(ncc)
                if seen is not None:
                    colours.append(seen)
            features[k, column["door_view_ncc"]] = float(np.mean(door_views)) if door_views else 0.0
            if colours:
                one_way = np.mean([colour.features for colour in colours], axis=0)
                features[k, len(FEATURES) : len(FEATURES) + ONE_WAY] = one_way
            if len(colours) == 2:
                features[k, len(FEATURES) + ONE_WAY :] = _two_way(*colours)
    return features


def logistic_scores(
    features: np.ndarray, rotation_case: np.ndarray, weights: dict = WEIGHTS
) -> np.ndarray:
    scores = np.zeros(len(features))
    for case, w in weights.items():
        rows = rotation_case == case
        logit = w[0] + features[rows] @ w[1:]
        scores[rows] = 1.0 / (1.0 + np.exp(-logit))
    return scores


class GeometricVerifier:
    """Layout geometry and BEV texture agreement, combined by fixed logistic weights."""

    name = "geometric"
    # The lowest cut with precision >= 0.95 on the held-out synthetic tours (see WEIGHTS).
    default_threshold = 0.9

    def score(self, hypotheses, tour, bevs, progress=None) -> np.ndarray:
        return logistic_scores(
            geometric_features(hypotheses, tour, bevs, progress), hypotheses.rotation_case
        )
